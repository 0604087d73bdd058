"""``POST /v1/rollout``: one stateless round — conditioning frames and a joint chunk in, predicted frames out."""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, Depends, Request
from starlette.concurrency import run_in_threadpool

from api import schemas as S
from api.auth import require_key
from api.bodies import MSGPACK, reply
from api.checks import check_chunk, check_frames, check_joints, find_model
from api.deps import ConfigDep, EngineDep, body
from api.engine import round_timings
from api.openapi import body_doc

__all__ = ["router"]

router = APIRouter(tags=["world model"], dependencies=[Depends(require_key)])

RolloutBody = Annotated[S.RolloutRequest, Depends(body(S.RolloutRequest))]


@router.post(
    "/v1/rollout",
    openapi_extra=body_doc(S.RolloutRequest),
    responses={200: {"model": S.RolloutResponse, "content": {MSGPACK: {}}}},
)
async def rollout(request: Request, req: RolloutBody, engine: EngineDep, config: ConfigDep):
    """Stateless: the frames the world model predicts for one joint chunk from one conditioning observation."""
    mid, wm = find_model(engine, req.model)
    frames = check_frames(wm, req.frames)
    chunk = check_chunk(wm, req.actions, config.max_chunk)
    joints = check_joints(wm, req.joints)
    t0 = time.perf_counter()
    state = await engine.start(mid, frames, joints, req.seed)
    res = await engine.stateless_round(mid, state, chunk, req.steps or config.steps)
    out = {c: res.frames[:, v] for v, c in enumerate(wm.cameras)}
    payload = {
        "model": mid,
        "ee_poses": [] if res.ee_poses is None else res.ee_poses.tolist(),  # [] for a robot without kinematics
        "rounds": state.rounds,
        "timings": {**round_timings(res), "server_s": time.perf_counter() - t0},
    }
    return await run_in_threadpool(reply, request, payload, out, req.image_format)
