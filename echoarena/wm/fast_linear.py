"""``nn.Linear`` whose matrix products on a CPU go through oneDNN where that kernel is the faster one.

Why: on this project's machine (an AMD EPYC, Zen 5) PyTorch's float32 ``addmm``/``mm`` call MKL, which is slower
on most of the DiT's shapes than oneDNN's inner product — the kernel ``torch.ops.mkldnn._linear_pointwise``, which
inductor uses for frozen inference graphs — and on others no faster (BENCHMARKS.md: ``python -m
benchmarks.dit_vs_irasim`` times the DiT with and without this module, ``python -m benchmarks.train_step`` a
training step). Which is faster depends on the shape and on how the operands lie in memory, so each product is
timed once per shape, both ways (and oneDNN with its operands swapped, ``(B Aᵀ)ᵀ``), and the fastest is kept for
the process: the forward product ``x Wᵀ`` and the two of the backward pass, ``g W`` (the input's gradient) and
``gᵀ x`` (the weight's).

Every candidate computes the same float32 product (the same values up to the order of the sums), so choosing by
speed changes no result beyond rounding. The fast path is taken only where it applies: a CPU float32 input with
at least ``MIN_ROWS`` rows, no autocast (``--bf16`` keeps its own kernels), not while ``torch.compile`` traces (inductor
plans its own GEMMs), and oneDNN present; everything else is ``F.linear``. ``ECHOARENA_ONEDNN_LINEAR=0`` in the
environment turns it off; :func:`turned_off` does for a block (the benchmarks' baselines).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["Linear", "enabled", "linear", "product_choices", "turned_off"]

MIN_ROWS = 1024  # below this the products are small enough that the per-call cost of choosing dominates
_TRIALS = 3  # timed calls per candidate, after one warm-up; the minimum is compared


def _onednn_present() -> bool:
    return hasattr(torch.ops.mkldnn, "_linear_pointwise") and torch.backends.mkldnn.is_available()


_PRESENT = _onednn_present()
_OFF = [0]  # depth of `turned_off` blocks


def enabled() -> bool:
    """Whether the fast path may be taken here (oneDNN present, not turned off in the environment or a block)."""
    return _PRESENT and not _OFF[0] and os.environ.get("ECHOARENA_ONEDNN_LINEAR", "1") != "0"


@contextmanager
def turned_off() -> Iterator[None]:
    """Every linear layer by ``F.linear`` (PyTorch's own kernel) inside the block: a benchmark's baseline."""
    _OFF[0] += 1
    try:
        yield
    finally:
        _OFF[0] -= 1


def _nt(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b.T`` through oneDNN's inner product (a [m, k], b [n, k], either may be a strided view)."""
    return torch.ops.mkldnn._linear_pointwise(a, b, None, "none", [], "")


# a product a @ b.T ([m, k] × [n, k] → [m, n]) three ways; the swapped one returns a transposed view
_CANDIDATES: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {
    "mkl": lambda a, b: torch.mm(a, b.t()),
    "onednn": _nt,
    "onednn-swapped": lambda a, b: _nt(b, a).t(),
}
_CHOSEN: dict[tuple, str] = {}


def product_choices() -> dict[tuple, str]:
    """What was chosen so far, keyed by (which product, m, k, n, a's strides, b's strides): for a benchmark's record."""
    return dict(_CHOSEN)


def _product(which: str, a: torch.Tensor, b: torch.Tensor, contiguous: bool) -> torch.Tensor:
    """``a @ b.T`` by the candidate this shape chose (choosing first if it has not); ``contiguous`` asks for a
    row-major result (an activation that later ops view), and the swapped candidate is timed with that copy."""
    key = (which, a.shape[0], a.shape[1], b.shape[0], a.stride(), b.stride())
    name = _CHOSEN.get(key)
    if name is None:
        name = _CHOSEN[key] = _choose(a, b, contiguous)
    out = _CANDIDATES[name](a, b)
    return out.contiguous() if contiguous else out


def _choose(a: torch.Tensor, b: torch.Tensor, contiguous: bool) -> str:
    best, best_s = "mkl", float("inf")
    with torch.no_grad():
        for name, fn in _CANDIDATES.items():
            fn(a, b)  # warm-up: oneDNN builds its primitive for the shape on first use
            times = []
            for _ in range(_TRIALS):
                start = time.perf_counter()
                out = fn(a, b)
                if contiguous:
                    out = out.contiguous()
                times.append(time.perf_counter() - start)
            if min(times) < best_s:
                best, best_s = name, min(times)
    return best


class _LinearFunction(torch.autograd.Function):
    """``x Wᵀ + b`` and its gradients, each of the three products by its shape's fastest kernel."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        x2 = x.reshape(-1, x.shape[-1]).contiguous()  # a no-op for the usual input; a strided one is laid out once
        ctx.save_for_backward(x2, weight)
        ctx.in_shape, ctx.has_bias = x.shape, bias is not None
        y = _product("forward", x2, weight, contiguous=True)
        if bias is not None:
            y.add_(bias)
        return y.view(*x.shape[:-1], weight.shape[0])

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        x2, weight = ctx.saved_tensors
        g = grad.reshape(-1, grad.shape[-1]).contiguous()  # e.g. the expanded gradient of a mean, stride 0
        gx = gw = gb = None
        if ctx.needs_input_grad[0]:
            gx = _product("grad_input", g, weight.t(), contiguous=True).view(ctx.in_shape)
        if ctx.needs_input_grad[1]:
            gw = _product("grad_weight", g.t(), x2.t(), contiguous=False)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            gb = g.sum(0)
        return gx, gw, gb


def _applies(x: torch.Tensor, weight: torch.Tensor) -> bool:
    return (
        x.device.type == "cpu"
        and x.dtype == torch.float32
        and weight.dtype == torch.float32
        and x.dim() >= 2
        and x.numel() // max(x.shape[-1], 1) >= MIN_ROWS
        and not torch.is_autocast_enabled("cpu")
        and not torch.compiler.is_compiling()
        and enabled()
    )


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``F.linear``, by the fastest kernel for the shape where the fast path applies (see the module docstring)."""
    if _applies(x, weight):
        return _LinearFunction.apply(x, weight, bias)
    return F.linear(x, weight, bias)


class Linear(nn.Linear):
    """``nn.Linear`` (same parameters, same state-dict keys, same initialisation) computed by :func:`linear`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)
