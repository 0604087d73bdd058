"""``GET /v1/models``: the world models served, with what a client needs to drive each."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from api import schemas as S
from api.auth import require_key
from api.deps import EngineDep
from echoarena.twin.tasks import TASKS

__all__ = ["router"]

router = APIRouter(tags=["service"], dependencies=[Depends(require_key)])


@router.get("/v1/models", response_model=list[S.ModelInfo])
async def list_models(engine: EngineDep):
    return [
        S.ModelInfo(
            id=k,
            default=k == engine.default,
            action_interface=m.interface_name,
            embodiment=m.embodiment.name,
            cameras=m.cameras,
            image_size=list(m.image_size),
            joint_names=m.embodiment.action_names,
            round_frames=m.round_len,
            tasks=sorted(TASKS),
            precision=m.precision,
            detail_carry=m.detail_carry,
            reproject_from=m.reproject_from,
        )
        for k, m in engine.models.items()
    ]
