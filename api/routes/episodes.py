"""A key's episodes: list them, read one's record, download its MCAP file."""

from __future__ import annotations

import json

from fastapi import APIRouter, Depends
from fastapi.responses import FileResponse
from starlette.concurrency import run_in_threadpool

from api import schemas as S
from api.auth import require_key
from api.deps import IndexDep, Owner
from api.errors import ApiError

__all__ = ["router", "episode_info"]

router = APIRouter(tags=["episodes"], dependencies=[Depends(require_key)])


def _row(index, ep_id: str, owner: str) -> dict:
    row = index.get(ep_id, owner=owner)
    if row is None:
        raise ApiError(404, f"unknown episode {ep_id!r}", "path.episode")
    return row


def episode_info(row: dict) -> S.EpisodeInfo:
    """An index row as the API describes an episode."""
    judge = row.get("judge")
    if isinstance(judge, str):
        judge = json.loads(judge)
    succ = row.get("success")
    return S.EpisodeInfo(
        id=row["id"],
        policy=row.get("policy"),
        task=row.get("task"),
        seed=row.get("seed"),
        model=row.get("model"),
        action_interface=row.get("action_interface"),
        status=row["status"],
        steps=row.get("steps"),
        rounds=row.get("rounds"),
        success=None if succ is None else bool(succ),
        judge=judge,
        label=row.get("label"),
        created=row["created"],
        finished=row.get("finished"),
        mcap=f"/v1/episodes/{row['id']}/mcap",
    )


@router.get("/v1/episodes", response_model=list[S.EpisodeInfo])
async def list_episodes(owner: Owner, index: IndexDep, policy: str | None = None, task: str | None = None):
    filters = {k: v for k, v in (("policy", policy), ("task", task)) if v is not None}
    rows = await run_in_threadpool(index.list, owner=owner, **filters)
    return [episode_info(r) for r in rows]


@router.get("/v1/episodes/{episode}", response_model=S.EpisodeInfo)
async def get_episode(episode: str, owner: Owner, index: IndexDep):
    return episode_info(await run_in_threadpool(_row, index, episode, owner))


@router.get(
    "/v1/episodes/{episode}/mcap",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, 409: {"model": S.ErrorBody}},
)
async def get_mcap(episode: str, owner: Owner, index: IndexDep):
    """The episode's MCAP file (opens in Foxglove)."""
    row = await run_in_threadpool(_row, index, episode, owner)
    if row["status"] == "running":
        raise ApiError(409, "the episode is still running; close its session first", "path.episode")
    return FileResponse(row["path"], media_type="application/octet-stream", filename=f"{episode}.mcap")
