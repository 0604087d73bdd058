"""ActionDiT against IRASim's own model class, side by side in one process, at one config.

    git --git-dir=<IRASim mirror> archive c72b6da models/irasim.py | tar -x -C /tmp/irasim
    python -m benchmarks.dit_vs_irasim --irasim /tmp/irasim --write BENCHMARKS.md

The config (1 view, 4×16×16 latents, 16 frames, hidden 256, depth 8, 4 heads, patch 2, 7-d actions, fp32, 2 threads)
is the one both models can express; IRASim is its Frame-Ada variant (``extras=3``, the ``rt1`` 7-d action layout),
the one ActionDiT follows. IRASim imports two layers from timm, which pulls torchvision (it does not import beside
this machine's CPU torch); they are given here as timm defines them (``Mlp``: fc1 → GELU → fc2; ``PatchEmbed``: a
stride-p convolution, flattened), so IRASim's own code runs unchanged; its other import, einops, comes with the
project's ``lerobot`` extra (``make test`` installs it) or ``pip install einops``. Runs alternate between the models
so that machine noise hits them alike; medians and their ratios are reported.

ActionDiT's linear layers run by ``echoarena.wm.fast_linear`` (each matrix product by the faster of MKL and oneDNN
for its shape: on this machine's AMD CPU PyTorch's MKL path reaches well under half of oneDNN's throughput on most of
these shapes). That is a kernel, not the architecture, so each pass is also timed with ActionDiT on PyTorch's own
kernel and with IRASim's ``nn.Linear`` layers on ActionDiT's (``same kernel``): the ratio at equal kernels is what the
architecture and its code are worth, the headline ratio what a user of each project's code gets.

With ``--compile`` each pass is also timed with both models under ``torch.compile`` (inductor, static shapes, warmed
up before timing): EchoArena's training runs the DiT that way (``echoarena train --compile``), IRASim's code ships
with its ``@torch.compile`` commented out. Compiled vs compiled says what the architecture costs; compiled ActionDiT
vs eager IRASim says what each project's own training loop runs.
"""

from __future__ import annotations

import contextlib
import importlib.util
import statistics
import sys
import time
import types
from pathlib import Path

import torch
from torch import nn

from benchmarks.common import add_pause, add_write, parser, paused, write_section
from echoarena.wm import fast_linear
from echoarena.wm.dit import ActionDiT

CFG = {"views": 1, "channels": 4, "size": 16, "frames": 16, "hidden": 256, "depth": 8, "heads": 4, "patch": 2}
ACTION_DIM = 7


def _timm_shim() -> None:
    """``timm.models.vision_transformer.{Mlp, PatchEmbed}`` as timm writes them, for IRASim's import."""

    class Mlp(nn.Module):
        def __init__(self, in_features, hidden_features=None, out_features=None, act_layer=nn.GELU, drop=0.0):
            super().__init__()
            hidden_features, out_features = hidden_features or in_features, out_features or in_features
            self.fc1, self.act, self.drop1 = nn.Linear(in_features, hidden_features), act_layer(), nn.Dropout(drop)
            self.fc2, self.drop2 = nn.Linear(hidden_features, out_features), nn.Dropout(drop)

        def forward(self, x):
            return self.drop2(self.fc2(self.drop1(self.act(self.fc1(x)))))

    class PatchEmbed(nn.Module):
        def __init__(self, img_size=224, patch_size=16, in_chans=3, embed_dim=768, bias=True):
            super().__init__()
            self.img_size, self.patch_size = (img_size, img_size), (patch_size, patch_size)
            self.grid_size = (img_size // patch_size, img_size // patch_size)
            self.num_patches = self.grid_size[0] * self.grid_size[1]
            self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size, bias=bias)

        def forward(self, x):
            return self.proj(x).flatten(2).transpose(1, 2)

    vt = types.ModuleType("timm.models.vision_transformer")
    vt.Mlp, vt.PatchEmbed = Mlp, PatchEmbed
    models = types.ModuleType("timm.models")
    models.vision_transformer = vt
    timm = types.ModuleType("timm")
    timm.models = models
    sys.modules.update({"timm": timm, "timm.models": models, "timm.models.vision_transformer": vt})


def load_irasim(folder: Path):
    src = folder / "models" / "irasim.py"
    if not src.is_file():
        raise SystemExit(f"--irasim {folder}: no models/irasim.py there (a checkout of bytedance/IRASim)")
    if "timm" not in sys.modules:
        try:
            import timm.models.vision_transformer  # noqa: F401
        except Exception:
            _timm_shim()
    spec = importlib.util.spec_from_file_location("irasim_models", src)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    c = CFG
    args = types.SimpleNamespace(dataset="rt1", final_frame_ada=True)
    return mod.IRASim(
        input_size=c["size"],
        patch_size=c["patch"],
        in_channels=c["channels"],
        hidden_size=c["hidden"],
        depth=c["depth"],
        num_heads=c["heads"],
        num_frames=c["frames"],
        learn_sigma=False,
        extras=3,
        args=args,
    )


def on_fast_linear(model: nn.Module) -> nn.Module:
    """``model`` with every ``nn.Linear`` computed by ActionDiT's kernel choice (same parameters, same values up to
    rounding): IRASim on the same kernel, for the like-for-like ratio."""
    for m in model.modules():
        if type(m) is nn.Linear:
            m.__class__ = fast_linear.Linear
    return model


def ours() -> ActionDiT:
    """At the benchmark's config, with the twin preset's choices of what the config leaves open (the activation)."""
    from echoarena.wm.presets import get_preset

    c = CFG
    return ActionDiT(
        mlp_activation=get_preset("twin").model.get("mlp_activation", "gelu_tanh"),
        in_channels=c["channels"],
        latent_height=c["size"],
        latent_width=c["size"],
        num_views=c["views"],
        num_frames=c["frames"],
        patch_size=c["patch"],
        hidden_size=c["hidden"],
        depth=c["depth"],
        num_heads=c["heads"],
        action_dim=ACTION_DIM,
    )


def _calls(model, kind: str, batch: int, compiled: bool = False, pytorch_linear: bool = False):
    c = CFG
    F, C, S = c["frames"], c["channels"], c["size"]
    t = torch.full((batch,), 500)
    a = torch.randn(batch, F - 1, ACTION_DIM)  # action i conditions frame i + 1 in both
    # ActionDiT's latents carry a view axis: [B, F, V, C, h, w]; IRASim's are [B, F, C, h, w]
    x = torch.randn(batch, F, 1, C, S, S) if isinstance(model, ActionDiT) else torch.randn(batch, F, C, S, S)
    net = torch.compile(model, dynamic=False) if compiled else model

    def fwd():
        return net(x, t, a)

    if kind == "forward":

        def once():
            with torch.no_grad():
                fwd()
    else:

        def once():
            model.zero_grad(set_to_none=True)
            fwd().square().mean().backward()

    def run():
        with fast_linear.turned_off() if pytorch_linear else contextlib.nullcontext():
            once()

    return run


def measure(irasim_folder: Path, repeats: int, compile_too: bool = False) -> list[dict]:
    torch.manual_seed(0)
    theirs = load_irasim(irasim_folder)
    mine = ours()
    torch.manual_seed(0)
    theirs_same = on_fast_linear(load_irasim(irasim_folder))
    rows = []
    for kind, batch in (("forward", 1), ("forward", 16), ("forward+backward", 8)):
        for m in (mine, theirs, theirs_same):
            m.eval()  # no dropout either side; IRASim's training-time random action masking is not timed
        runs = {
            "ActionDiT": _calls(mine, kind, batch),
            "IRASim": _calls(theirs, kind, batch),
            "ActionDiT, PyTorch's linear": _calls(mine, kind, batch, pytorch_linear=True),
            "IRASim, same kernel": _calls(theirs_same, kind, batch),
        }
        if compile_too:
            runs.update(
                {
                    "ActionDiT compiled": _calls(mine, kind, batch, compiled=True),
                    "IRASim compiled": _calls(theirs, kind, batch, compiled=True),
                }
            )
        times: dict[str, list[float]] = {k: [] for k in runs}
        for fn in runs.values():
            fn()  # warm-up (and, compiled, the compile itself)
            fn()
        for _ in range(repeats):
            for name, fn in runs.items():  # alternate, so noise hits all alike
                s = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - s)
        med = {k: statistics.median(v) for k, v in times.items()}
        row = {
            "kind": kind,
            "batch": batch,
            "actiondit_ms": med["ActionDiT"] * 1e3,
            "irasim_ms": med["IRASim"] * 1e3,
            "speedup": med["IRASim"] / med["ActionDiT"],
            "actiondit_pytorch_linear_ms": med["ActionDiT, PyTorch's linear"] * 1e3,
            "irasim_same_kernel_ms": med["IRASim, same kernel"] * 1e3,
            "speedup_pytorch_linear": med["IRASim"] / med["ActionDiT, PyTorch's linear"],
            "speedup_same_kernel": med["IRASim, same kernel"] / med["ActionDiT"],
        }
        if compile_too:
            row.update(
                actiondit_compiled_ms=med["ActionDiT compiled"] * 1e3,
                irasim_compiled_ms=med["IRASim compiled"] * 1e3,
                speedup_compiled=med["IRASim compiled"] / med["ActionDiT compiled"],
                speedup_compiled_vs_eager=med["IRASim"] / med["ActionDiT compiled"],
            )
        rows.append(row)
    params = (sum(p.numel() for p in mine.parameters()), sum(p.numel() for p in theirs.parameters()))
    for r in rows:
        r["params"] = params
    return rows


GEMM_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::addbmm", "mkldnn::_linear_pointwise")


def breakdown(irasim_folder: Path, batch: int = 8, repeats: int = 5) -> list[dict]:
    """Where a forward+backward pass goes, per model: its FLOPs (``torch.utils.flop_counter``, the matmuls and
    convolutions autograd runs) and, over ``repeats`` profiled passes alternating between the models (medians),
    the time in matrix products (GEMM: mm, addmm, bmm, oneDNN's inner product) against everything else
    (elementwise ops, norms, copies). Both models' FLOPs are nearly all in the same GEMMs, so the speed ratio of the
    pass is bounded by how much of the rest one model saves."""
    from torch.utils.flop_counter import FlopCounterMode

    torch.manual_seed(0)
    models = {
        "ActionDiT": ours(),
        "IRASim": load_irasim(irasim_folder),
        "IRASim, same kernel": on_fast_linear(load_irasim(irasim_folder)),
    }
    fns, flops = {}, {}
    for name, m in models.items():
        m.eval()
        fns[name] = _calls(m, "forward+backward", batch)
        fns[name]()
        # counted on PyTorch's kernel: the counter has no formula for oneDNN's inner product, and the FLOPs are the
        # architecture's whichever kernel runs them
        with fast_linear.turned_off(), FlopCounterMode(display=False) as fc:
            fns[name]()
        flops[name] = fc.get_total_flops()
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            with torch.profiler.profile() as prof:
                fn()
            ops = prof.key_averages()
            times[name].append(
                (
                    sum(e.self_cpu_time_total for e in ops) / 1e3,
                    sum(e.self_cpu_time_total for e in ops if e.key in GEMM_OPS) / 1e3,
                )
            )
    return [
        {
            "model": name,
            "gflop": flops[name] / 1e9,
            "total_ms": statistics.median(t for t, _ in v),
            "gemm_ms": statistics.median(g for _, g in v),
        }
        for name, v in times.items()
    ]


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--irasim", type=Path, required=True, help="a folder holding IRASim's models/irasim.py")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--compile", action="store_true", help="also time both models under torch.compile")
    ap.add_argument(
        "--profile", action="store_true", help="also break one forward+backward pass down: FLOPs, GEMM vs the rest"
    )
    add_pause(ap)
    add_write(ap, "write the section into this markdown file (BENCHMARKS.md)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with paused(args.pause):
        rows = measure(args.irasim, args.repeats, args.compile)
    p_ours, p_theirs = rows[0]["params"]
    lines = [
        "## ActionDiT vs IRASim's model class (same config, side by side)",
        "",
        f"1 view, 4×16×16 latents, 16 frames, hidden 256, depth 8, 4 heads, patch 2, 7-d actions, fp32, "
        f"{args.threads} threads; IRASim `models/irasim.py` at c72b6da, Frame-Ada (`extras=3`). Parameters: "
        f"ActionDiT {p_ours / 1e6:.2f}M, IRASim {p_theirs / 1e6:.2f}M. Medians of {args.repeats} alternating runs.",
        "",
        "ActionDiT's linear layers by `echoarena.wm.fast_linear` (the faster of MKL and oneDNN per product shape); "
        "beside them ActionDiT on PyTorch's own linear kernel, and IRASim's `nn.Linear` layers on ActionDiT's "
        "kernel choice: the last column compares the two architectures at equal kernels.",
        "",
        "| pass | batch | ActionDiT (ms) | IRASim (ms) | ActionDiT speed ÷ IRASim's | ActionDiT, PyTorch's linear "
        "(ms) | its speed ÷ IRASim's | IRASim, same kernel (ms) | ActionDiT ÷ IRASim, same kernel |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['kind']} | {r['batch']} | {r['actiondit_ms']:.0f} | {r['irasim_ms']:.0f} | {r['speedup']:.2f}× | "
            f"{r['actiondit_pytorch_linear_ms']:.0f} | {r['speedup_pytorch_linear']:.2f}× | "
            f"{r['irasim_same_kernel_ms']:.0f} | {r['speedup_same_kernel']:.2f}× |"
        )
    if args.compile:
        lines += [
            "",
            "Both under `torch.compile` (inductor, static shapes), in the same alternation; the last column is "
            "ActionDiT as `echoarena train --compile` runs it against IRASim's class as IRASim's code runs it (eager).",
            "",
            "| pass | batch | ActionDiT compiled (ms) | IRASim compiled (ms) | compiled ÷ compiled | "
            "ActionDiT compiled ÷ IRASim eager |",
            "|---|---|---|---|---|---|",
        ]
        for r in rows:
            lines.append(
                f"| {r['kind']} | {r['batch']} | {r['actiondit_compiled_ms']:.0f} | {r['irasim_compiled_ms']:.0f} | "
                f"{r['speedup_compiled']:.2f}× | {r['speedup_compiled_vs_eager']:.2f}× |"
            )
    if args.profile:
        with paused(args.pause):
            parts = breakdown(args.irasim)
        a, b, same = parts
        lines += [
            "",
            "Where one forward+backward pass (batch 8, eager) goes, from the profiler (medians of 5 profiled passes "
            "each, alternating; self time of the matrix products — mm, addmm, bmm and oneDNN's inner product — "
            "against every other op) and "
            "`torch.utils.flop_counter`:",
            "",
            "| model | GFLOP | profiled total (ms) | GEMM (ms) | the rest (ms) | GEMM share |",
            "|---|---|---|---|---|---|",
        ]
        for r in parts:
            lines.append(
                f"| {r['model']} | {r['gflop']:.1f} | {r['total_ms']:.0f} | {r['gemm_ms']:.0f} | "
                f"{r['total_ms'] - r['gemm_ms']:.0f} | {r['gemm_ms'] / r['total_ms']:.0%} |"
            )
        lines += [
            "",
            f"Both do nearly the same matrix products ({a['gflop']:.1f} vs {b['gflop']:.1f} GFLOP). ActionDiT's "
            f"profiled pass is {b['total_ms'] / a['total_ms']:.2f}× IRASim's as IRASim's code runs, "
            f"{same['total_ms'] / a['total_ms']:.2f}× IRASim's on the same kernel; outside the matrix products "
            f"ActionDiT runs {a['total_ms'] - a['gemm_ms']:.0f} ms of other ops, IRASim "
            f"{same['total_ms'] - same['gemm_ms']:.0f} ms.",
        ]
    body = "\n".join(lines)
    print(body)
    if args.write:
        cmd = f"python -m benchmarks.dit_vs_irasim --irasim {args.irasim} --repeats {args.repeats}"
        cmd += " --compile" if args.compile else ""
        cmd += " --profile" if args.profile else ""
        cmd += f" --threads {args.threads}" if args.threads != 2 else ""
        write_section(args.write, "dit-vs-irasim", body, cmd)


if __name__ == "__main__":
    main()
