"""Closed-loop sessions: start one (a twin task's scene or uploaded frames), step it chunk by chunk, close it.

Each session is an episode: its MCAP log opens with the first observation and takes every executed chunk.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request
from starlette.concurrency import run_in_threadpool

from api import schemas as S
from api.auth import require_key
from api.bodies import MSGPACK, reply
from api.checks import check_chunk, check_frames, check_joints, find_model
from api.deps import ConfigDep, CurrentSession, EngineDep, Owner, SessionsDep, body, optional_body
from api.engine import round_timings, twin_first_frames
from api.errors import ApiError
from api.openapi import body_doc
from api.sessions import SessionBusy, TooManySessions
from echoarena.scenes import twin_scene_problem
from echoarena.twin.tasks import TASKS

__all__ = ["router"]

router = APIRouter(tags=["sessions"], dependencies=[Depends(require_key)])

CreateBody = Annotated[S.SessionCreate, Depends(body(S.SessionCreate))]
StepBody = Annotated[S.StepRequest, Depends(body(S.StepRequest))]
CloseBody = Annotated[S.CloseRequest, Depends(optional_body(S.CloseRequest))]


@router.post(
    "/v1/sessions",
    openapi_extra=body_doc(S.SessionCreate),
    responses={200: {"model": S.SessionInfo, "content": {MSGPACK: {}}}},
)
async def create_session(
    request: Request, owner: Owner, req: CreateBody, engine: EngineDep, sessions: SessionsDep, config: ConfigDep
):
    """Start a closed-loop episode; its first observation comes back, and its MCAP log is opened."""
    mid, wm = find_model(engine, req.model)
    try:
        sessions.check_room(owner)
    except TooManySessions:
        n = config.max_sessions_per_key
        raise ApiError(429, f"this key has {n} open sessions; close some first", None) from None
    if (req.task is None) == (req.frames is None):
        raise ApiError(
            422, "send either a twin task (with a seed) or uploaded frames, not both or neither", "body.task"
        )
    if req.task is not None:
        if req.task not in TASKS:
            raise ApiError(422, f"unknown task {req.task!r}; the twin tasks are {sorted(TASKS)}", "body.task")
        if req.joints is not None:
            raise ApiError(
                422, "a twin task starts at its home pose; joints are only for uploaded frames", "body.joints"
            )
        problem = twin_scene_problem(wm.cameras, wm.embodiment)
        if problem:
            raise ApiError(422, f"model {mid}: {problem}; upload its first frames instead", "body.task")
        first = await run_in_threadpool(twin_first_frames, wm, req.task, req.seed)
        instruction = TASKS[req.task].instruction
    else:
        first = check_frames(wm, req.frames)
        instruction = req.instruction or ""
    joints = check_joints(wm, req.joints)
    state = await engine.start(mid, first, joints, req.seed)
    s = await sessions.open(
        owner,
        mid,
        state,
        first,
        joints,
        policy=req.policy,
        task=req.task,
        seed=req.seed,
        instruction=instruction,
        steps_per_round=req.steps or config.steps,
        image_format=req.image_format,
    )
    payload = {
        "session": s.id,
        "model": mid,
        "cameras": wm.cameras,
        "image_size": list(wm.image_size),
        "joint_names": wm.embodiment.action_names,
        "action_dim": wm.embodiment.action_dim,
        "instruction": instruction,
        "max_chunk": config.max_chunk,
        "joints": joints.tolist(),
        "expires_in_s": config.session_ttl_s,
        "episode": s.episode_id,
    }
    return await run_in_threadpool(reply, request, payload, {c: first[c][None] for c in wm.cameras}, req.image_format)


@router.post(
    "/v1/sessions/{session}/step",
    openapi_extra=body_doc(S.StepRequest),
    responses={200: {"model": S.StepResponse, "content": {MSGPACK: {}}}, 409: {"model": S.ErrorBody}},
)
async def step(
    request: Request, s: CurrentSession, req: StepBody, engine: EngineDep, sessions: SessionsDep, config: ConfigDep
):
    """Execute a joint chunk in the world model: one generated frame per action, logged to the episode."""
    chunk = check_chunk(engine.models[s.model_id], req.actions, config.max_chunk)
    try:
        out = await sessions.step(s, chunk)
    except SessionBusy:
        raise ApiError(409, "a step of this session is still running; wait for its reply", "path.session") from None
    n = len(chunk) if req.decode_last is None else min(req.decode_last, len(chunk))
    payload = {
        "ee_poses": out.result.ee_poses.tolist(),
        "steps": s.steps,
        "rounds": s.rounds,
        "timings": {**round_timings(out.result), "round_s": out.round_s, "log_s": out.log_s},
    }
    return await run_in_threadpool(
        reply, request, payload, {c: f[len(f) - n :] for c, f in out.frames.items()}, s.image_format
    )


@router.post("/v1/sessions/{session}/close", openapi_extra=body_doc(S.CloseRequest))
async def close_session(s: CurrentSession, req: CloseBody, sessions: SessionsDep) -> dict:
    """End the episode: its MCAP file is finished and indexed; returns the episode id."""
    await sessions.finish(s, req.label, "finished")
    return {
        "episode": s.episode_id,
        "steps": s.steps,
        "rounds": s.rounds,
        "mcap": f"/v1/episodes/{s.episode_id}/mcap",
    }
