"""``echoarena.wm.fast_linear``: the same values and gradients as ``F.linear`` whichever kernel a shape chose, and
the plain path wherever the fast one does not apply."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from echoarena.wm import fast_linear
from echoarena.wm.dit import ActionDiT
from echoarena.wm.fast_linear import Linear

needs_onednn = pytest.mark.skipif(not fast_linear.enabled(), reason="oneDNN's inner product is not in this torch")


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).detach().norm() / b.detach().norm().clamp_min(1e-12))


def _check(x: torch.Tensor, bias: bool, reduce) -> None:
    """Forward and the three gradients of the fast path against ``F.linear`` on the same leaf tensors."""
    torch.manual_seed(1)
    w = torch.randn(96, x.shape[-1], requires_grad=True)
    b = torch.randn(96, requires_grad=True) if bias else None
    xa = x.detach().clone().requires_grad_(True)
    xb = x.detach().clone().requires_grad_(True)
    y_fast = fast_linear.linear(xa, w, b)
    assert y_fast.shape == (*x.shape[:-1], 96) and y_fast.is_contiguous()
    grads_fast = torch.autograd.grad(reduce(y_fast), [xa, w] + ([b] if bias else []))
    y_ref = F.linear(xb, w, b)
    grads_ref = torch.autograd.grad(reduce(y_ref), [xb, w] + ([b] if bias else []))
    assert _rel(y_fast, y_ref) < 1e-5
    for gf, gr in zip(grads_fast, grads_ref, strict=True):
        assert gf.shape == gr.shape
        assert _rel(gf, gr) < 1e-5


@needs_onednn
@pytest.mark.parametrize("bias", [True, False])
def test_matches_f_linear_forward_and_backward(bias: bool) -> None:
    torch.manual_seed(0)
    x = torch.randn(4, 512, 64)  # 2048 rows: the fast path
    _check(x, bias, lambda y: (y.sin() * torch.linspace(0, 1, y.shape[-1])).sum())
    assert any(k[0] == "forward" and k[1] == 2048 for k in fast_linear.product_choices())
    assert {k[0] for k in fast_linear.product_choices()} >= {"forward", "grad_input", "grad_weight"}
    assert set(fast_linear.product_choices().values()) <= {"mkl", "onednn", "onednn-swapped"}


@needs_onednn
def test_strided_input_and_stride_zero_gradient() -> None:
    """A transposed (non-contiguous) input, and the expanded stride-0 gradient a ``mean`` hands back."""
    torch.manual_seed(0)
    x = torch.randn(64, 2048).t()  # [2048, 64], column-major
    assert not x.is_contiguous()
    _check(x, True, lambda y: y.mean())


@needs_onednn
def test_every_candidate_agrees() -> None:
    torch.manual_seed(0)
    a, b = torch.randn(1500, 80), torch.randn(40, 80)
    ref = a @ b.t()
    for name, fn in fast_linear._CANDIDATES.items():
        assert _rel(fn(a, b), ref) < 1e-5, name


def _plain_path_taken(x: torch.Tensor, layer: Linear) -> bool:
    """Whether ``layer(x)`` went by ``F.linear``: its output's autograd node is PyTorch's, not ours."""
    y = layer(x)
    return "_LinearFunction" not in type(y.grad_fn).__name__


@needs_onednn
def test_falls_back_where_it_does_not_apply(monkeypatch: pytest.MonkeyPatch) -> None:
    layer = Linear(32, 16)
    big = torch.randn(fast_linear.MIN_ROWS, 32, requires_grad=True)
    assert not _plain_path_taken(big, layer)
    assert _plain_path_taken(torch.randn(fast_linear.MIN_ROWS - 1, 32, requires_grad=True), layer)  # too few rows
    assert _plain_path_taken(big.detach().double().requires_grad_(True), Linear(32, 16).double())  # not float32
    with fast_linear.turned_off():
        assert _plain_path_taken(big, layer)
        with fast_linear.turned_off():
            assert _plain_path_taken(big, layer)
        assert _plain_path_taken(big, layer)  # still inside the outer block
    assert not _plain_path_taken(big, layer)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = layer(big)
        assert y.dtype == torch.bfloat16  # autocast's own kernel, not a float32 product
    monkeypatch.setenv("ECHOARENA_ONEDNN_LINEAR", "0")
    assert not fast_linear.enabled()
    assert _plain_path_taken(big, layer)


def test_dit_keeps_nn_linear_parameters_and_state_dict_keys() -> None:
    """The layers are ``nn.Linear`` subclasses: checkpoints saved before the kernel load unchanged."""
    model = ActionDiT(
        num_views=1, in_channels=4, latent_height=8, latent_width=8, num_frames=4, action_dim=7,
        hidden_size=32, depth=1, num_heads=2, patch_size=2,
    )  # fmt: skip
    linears = [m for m in model.modules() if isinstance(m, torch.nn.Linear)]
    assert linears and any(type(m) is Linear for m in linears)
    keys = set(model.state_dict())
    assert {"blocks.0.qkv.weight", "blocks.0.qkv.bias", "blocks.0.ada.1.weight", "final.weight"} <= keys
    reloaded = ActionDiT.from_config(model.config)
    reloaded.load_state_dict(model.state_dict())  # strict: every key matches


@needs_onednn
def test_dit_forward_and_backward_match_pytorch_kernel() -> None:
    """A whole ActionDiT at a size that takes the fast path: outputs and parameter gradients as with PyTorch's own."""
    torch.manual_seed(0)
    model = ActionDiT(
        num_views=1, in_channels=4, latent_height=16, latent_width=16, num_frames=8, action_dim=7,
        hidden_size=64, depth=2, num_heads=2, patch_size=2,
    )  # fmt: skip
    for p in model.parameters():  # adaLN-Zero starts every block as the identity: give the gradients something to do
        torch.nn.init.normal_(p, std=0.05)
    x = torch.randn(2, 8, 1, 4, 16, 16)
    t = torch.full((2,), 500)
    a = torch.randn(2, 7, 7)  # action i conditions frame i + 1

    def run() -> tuple[torch.Tensor, list[torch.Tensor]]:
        model.zero_grad(set_to_none=True)
        out = model(x, t, a)
        out.square().mean().backward()
        return out.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]

    out_fast, grads_fast = run()
    with fast_linear.turned_off():
        out_ref, grads_ref = run()
    assert _rel(out_fast, out_ref) < 1e-4
    assert len(grads_fast) == len(grads_ref)
    assert max(_rel(gf, gr) for gf, gr in zip(grads_fast, grads_ref, strict=True)) < 1e-3


@needs_onednn
def test_inference_mode_and_no_grad() -> None:
    """The arena's rounds run without autograd: the same product, no graph kept."""
    torch.manual_seed(0)
    layer, x = Linear(64, 32), torch.randn(2048, 64)
    ref = F.linear(x, layer.weight, layer.bias)
    with torch.inference_mode():
        y = layer(x)
    assert y.grad_fn is None and _rel(y, ref) < 1e-5
    with torch.no_grad():
        y = layer(x)
    assert y.grad_fn is None and _rel(y, ref) < 1e-5
