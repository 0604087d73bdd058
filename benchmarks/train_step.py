"""One world-model training step, eager (with PyTorch's linear kernel and with ``echoarena.wm.fast_linear``'s)
against ``torch.compile`` (``echoarena train --compile``) and each in mixed precision (``--bf16``: the forward pass
under CPU autocast to bfloat16), side by side.

    python -m benchmarks.train_step --write BENCHMARKS.md

The DiT is the long pre-training run's (``echoarena/models/twin-joint``'s config: 2 views of 8×32×32
latents, patch 4, end-effector maps, hidden 160, depth 8), at the run's batch of 8 clips of 16 frames, freshly
initialised; a step is what ``train`` times: forward, the masked MSE on the predicted frames, backward, gradient
clipping and an AdamW step. The two step functions alternate so that machine noise hits both alike; medians and
their ratio are reported at each thread count, and the compile's own cost: the first compiled step, with inductor's
on-disk cache emptied (a new machine's first leg; a resumed leg on the same machine reuses the kernels). bfloat16
pays where the CPU has matrix units for it (AMX; ``amx`` in the table's machine check), so the CPU's flags are printed
with the table.
"""

from __future__ import annotations

import contextlib
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch

from benchmarks.common import add_pause, add_write, parser, paused, write_section
from echoarena.wm import fast_linear
from echoarena.wm.dit import ActionDiT
from echoarena.wm.precision import bf16_forward
from echoarena.wm.train import compiled_forward

MODEL = Path(__file__).resolve().parents[1] / "echoarena" / "models" / "twin-joint"


def _dit(model: Path) -> ActionDiT:
    cfg = json.loads((model / "dit" / "config.json").read_text())
    torch.manual_seed(0)
    return ActionDiT(**{k: v for k, v in cfg.items() if not k.startswith("_")}).train()


def _step_fn(model: ActionDiT, net, batch: int, pytorch_linear: bool = False):
    c = model.config
    F, V, C, h, w = c.num_frames, c.num_views, c.in_channels, c.latent_height, c.latent_width
    k = model.context_frames
    x = torch.randn(batch, F, V, C, h, w)
    t = torch.randint(0, 1000, (batch,))
    a = torch.randn(batch, F - k, c.action_dim)
    maps = torch.rand(batch, F, V, model.map_channels, h, w) if model.map_channels else None
    # a reprojecting DiT (--reproject) also reads each frame's sampling grid into the conditioning frame
    grids = torch.rand(batch, F, V, h, w, 2) * 2.4 - 1.2 if model.reprojects else None
    target = torch.randn(batch, F - k, V, C, h, w)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step():
        with fast_linear.turned_off() if pytorch_linear else contextlib.nullcontext():
            _step()

    def _step():
        kw = {"maps": maps} if maps is not None else {}
        if grids is not None:
            kw["reproject"] = grids
        loss = torch.nn.functional.mse_loss(net(x, t, a, **kw)[:, k:], target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 0.1)
        opt.step()

    return step


def measure(model: Path, batch: int, repeats: int) -> dict:
    eager_model, compiled_model, bf16_model, bf16_compiled = _dit(model), _dit(model), _dit(model), _dit(model)
    plain_model = _dit(model)
    runs = {
        "eager_pytorch_linear": _step_fn(plain_model, plain_model, batch, pytorch_linear=True),
        "eager": _step_fn(eager_model, eager_model, batch),
        "compiled": _step_fn(compiled_model, compiled_forward(compiled_model), batch),
        "bf16": _step_fn(bf16_model, bf16_forward(bf16_model), batch),
        "bf16_compiled": _step_fn(bf16_compiled, bf16_forward(compiled_forward(bf16_compiled)), batch),
    }
    first = {}
    for name, fn in runs.items():
        s = time.perf_counter()
        fn()  # the compile happens here
        first[name] = time.perf_counter() - s
        fn()
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(repeats):
        for name, fn in runs.items():
            s = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - s)
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        "first": first,
        "median": med,
        "speedup": med["eager"] / med["compiled"],
        "speedup_onednn": med["eager_pytorch_linear"] / med["eager"],
        "speedup_bf16": med["eager"] / med["bf16"],
        "speedup_bf16_compiled": med["eager"] / med["bf16_compiled"],
        "params": eager_model.num_parameters(),
    }


def _cpu_flags() -> str:
    """Whether this CPU has bfloat16 matrix units (AMX) or only AVX-512 bfloat16 dot products."""
    have = [
        name
        for name, probe in (("AMX", "_is_amx_tile_supported"), ("AVX-512 BF16", "_is_avx512_bf16_supported"))
        if getattr(torch.cpu, probe, lambda: False)()
    ]
    return ", ".join(have) if have else "no bfloat16 units (AMX, AVX-512 BF16)"


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--model", type=Path, default=MODEL, help="a world model whose DiT config is timed")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="thread counts to measure at")
    add_pause(ap)
    add_write(ap, "write the section into this markdown file (BENCHMARKS.md)")
    args = ap.parse_args()
    rows = []
    with paused(args.pause), tempfile.TemporaryDirectory() as cache:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = cache  # a cold compile for the first thread count, as on a new machine
        for n in args.threads:
            torch.set_num_threads(n)
            rows.append((n, measure(args.model, args.batch, args.repeats)))
    params = rows[0][1]["params"]
    body = "\n".join(
        [
            "## A world-model training step, eager vs `torch.compile`, float32 vs bfloat16 autocast",
            "",
            f"The long pre-training run's DiT (`{args.model.name}` config, {params / 1e6:.2f}M parameters), batch "
            f"{args.batch}; forward + loss + backward + clipping + AdamW, the weights and optimiser in float32 and, "
            "for bf16 (`train --bf16`), the forward pass under CPU autocast to bfloat16. Medians of "
            f"{args.repeats} alternating steps, each speed as a ratio to the eager float32 step; the first step's "
            "time is the compile (cold for the first row, inductor's kernels cached after). CPU: "
            f"{_cpu_flags()}.",
            "",
            "The eager step's linear layers run by `echoarena.wm.fast_linear` (each product by the faster of MKL "
            "and oneDNN for its shape); the first column is the same eager step with PyTorch's own kernel "
            "(`fast_linear.turned_off()`), the ratio after it what the choice buys. Under `torch.compile` "
            "inductor plans the products itself.",
            "",
            "| threads | eager step, PyTorch's linear (s) | eager step (s) | eager ÷ PyTorch's linear | "
            "compiled ÷ eager | bf16 step (s) | bf16 ÷ eager | bf16 compiled ÷ eager | first compiled step (s) |",
            "|---|---|---|---|---|---|---|---|---|",
            *(
                f"| {n} | {r['median']['eager_pytorch_linear']:.2f} | {r['median']['eager']:.2f} | "
                f"{r['speedup_onednn']:.2f}× | {r['speedup']:.2f}× | {r['median']['bf16']:.2f} | "
                f"{r['speedup_bf16']:.2f}× | {r['speedup_bf16_compiled']:.2f}× | {r['first']['compiled']:.0f} |"
                for n, r in rows
            ),
        ]
    )
    print(body)
    if args.write:
        threads = " ".join(str(n) for n in args.threads)
        cmd = f"python -m benchmarks.train_step --batch {args.batch} --repeats {args.repeats} --threads {threads}"
        write_section(args.write, "train-step", body, cmd)


if __name__ == "__main__":
    main()
