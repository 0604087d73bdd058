"""Mixed precision on the CPU: the DiT's and the codec's matrix multiplies in bfloat16, everything around them float32.

On a CPU with AMX matrix units a bfloat16 matmul is several times a float32 one (BENCHMARKS.md: a training step
2.3x, 2.7x compiled; a batch-16 DiT forward 1.7x, a whole round with its frame decoding 1.9x); the weights stay
float32 and each output is handed back in float32, so what a caller sees is a float32 result within bfloat16's
rounding (~1% relative). It is a setting of an evaluation (a leaderboard's ``precision``, ``fidelity --precision``,
``serve --precision``), because its frames differ in the last bits.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable

import torch

__all__ = ["PRECISIONS", "autocast", "bf16_forward", "check_precision", "resolve_precision"]

PRECISIONS = ("fp32", "bf16")


def check_precision(value: str, field: str = "precision") -> str:
    if value not in PRECISIONS:
        raise ValueError(f"{field}: {value!r} is not one of {list(PRECISIONS)} (bf16 pays on a CPU with AMX)")
    return value


def resolve_precision(value: str, field: str = "precision") -> str:
    """``"auto"`` → ``"bf16"`` on a CPU with AMX matrix units (where it pays: BENCHMARKS.md), ``"fp32"`` elsewhere;
    ``"fp32"`` and ``"bf16"`` as they are. A run records what it resolved to, so its rows say how they were made."""
    if value == "auto":
        return "bf16" if torch.cpu._is_amx_tile_supported() else "fp32"
    if value not in PRECISIONS:
        raise ValueError(
            f"{field}: {value!r} is not one of {[*PRECISIONS, 'auto']} (bf16 pays on a CPU with AMX; auto picks it "
            "there and fp32 elsewhere)"
        )
    return value


def autocast(precision: str) -> contextlib.AbstractContextManager:
    """The context a forward pass of ``precision`` runs in (nothing for fp32)."""
    if check_precision(precision) == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def bf16_forward(net: Callable[..., torch.Tensor]) -> Callable[..., torch.Tensor]:
    """``net`` run under CPU autocast to bfloat16 (matmuls, attention), its output handed back in float32 so the loss
    or the sampler after it stays float32; the parameters it reads are the float32 ones."""

    def forward(*args, **kwargs) -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = net(*args, **kwargs)
        return out.float()

    return forward
