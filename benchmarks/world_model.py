"""World-model speed and quality, read together: matmul ceiling, DiT forward, end-to-end generation vs sampler steps.

    python -m benchmarks.world_model --data data/twin_heldout --write BENCHMARKS.md

1. This machine's matmul ceiling (fp32 and bf16 GEMM, 2048² and the DiT's own MLP shape), measured in the same run.
2. The default model's DiT forward at batch 1, 4, 16: median time, achieved GFLOP/s (counted FLOPs) and share of
   the fp32 ceiling.
3. Generation end to end (sampler + VAE decode of every frame) at each sampler step count and precision (fp32, and
   bf16: the DiT and the codec under CPU autocast, ``WorldModel.with_precision``), batch 1 and 16: generated
   view-frames per second; and open-loop fidelity (PSNR at step 15 and over a 3-round rollout, object IoU over the
   rollout) on held-out episodes at the same settings, so that speed and quality are read side by side.
"""

from __future__ import annotations

import numpy as np
import torch

from benchmarks.common import add_pause, add_write, median_time, parser, paused, write_section
from echoarena.data.lerobot_v3 import LeRobotV3Dataset
from echoarena.wm.fidelity import FidelityConfig, evaluate, summarise
from echoarena.wm.world_model import WorldModel


def matmul_ceiling(repeats: int, dit_shape: tuple[int, int, int]) -> dict:
    out = {}
    for dtype in (torch.float32, torch.bfloat16):
        for label, (m, k, n) in (("2048³", (2048, 2048, 2048)), ("DiT MLP", dit_shape)):
            a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
            t = median_time(lambda a=a, b=b: a @ b, repeats)
            out[(str(dtype).split(".")[-1], label)] = 2 * m * k * n / t / 1e9
    return out


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--model", default=None, help="world model folder (default: the shipped twin model)")
    ap.add_argument("--data", required=True, help="held-out dataset for the fidelity columns")
    ap.add_argument("--steps", default="50,20,10,5,2,1")
    ap.add_argument("--batches", default="1,16")
    ap.add_argument("--episodes", type=int, default=12, help="held-out episodes for fidelity")
    ap.add_argument("--sampler", default="ddim")
    ap.add_argument("--precisions", default="fp32", help="comma-separated: fp32, bf16 (rows for each)")
    add_pause(ap)
    ap.add_argument("--repeats", type=int, default=3)
    add_write(ap, "write the section into this BENCHMARKS.md")
    args = ap.parse_args()
    with paused(args.pause):
        body = _measure(args)
    print(body)
    if args.write:
        cmd = (
            "python -m benchmarks.world_model "
            + " ".join(
                f"--{k.replace('_', '-')} {v}"
                for k, v in vars(args).items()
                if v is not None and k not in ("write", "pause")
            )
            + f" --write {args.write}"
        )
        write_section(args.write, "world-model", body, cmd)


def _measure(args) -> str:
    torch.manual_seed(0)
    wm = WorldModel.from_pretrained(args.model)
    dit, cfg = wm.dit, wm.dit.config
    L = cfg.num_frames * cfg.num_views * (cfg.latent_height // cfg.patch_size) * (cfg.latent_width // cfg.patch_size)
    ceil = matmul_ceiling(args.repeats, (L, cfg.hidden_size, int(cfg.hidden_size * cfg.mlp_ratio)))
    fp32_peak = ceil[("float32", "2048³")]
    lines = [
        "## World model (default twin model)",
        "",
        f"Model `{wm.path}` ({wm.interface_name} interface), "
        f"{sum(p.numel() for p in dit.parameters()) / 1e6:.2f}M DiT parameters, "
        f"{dit.flops_per_sample() / 1e9:.2f} GFLOP per 16-frame clip forward; torch "
        f"{torch.__version__}, {torch.get_num_threads()} threads.",
        "",
        "### Matmul ceiling",
        "",
        "| dtype | shape | GFLOP/s |",
        "|---|---|---|",
    ]
    for (dt, label), v in ceil.items():
        lines.append(f"| {dt} | {label} | {v:.1f} |")

    lines += [
        "",
        "### DiT forward",
        "",
        "fp32 eager (the default), fp32 `torch.compile` (`WorldModel.compile()`, inductor; compile time not "
        "included: it is paid once per batch size), and eager under bf16 autocast (`WorldModel.with_precision"
        "('bf16')`; its effect on fidelity is in the generation table's bf16 rows, where measured).",
        "",
        "| batch | mode | median ms | GFLOP/s | share of fp32 2048³ ceiling |",
        "|---|---|---|---|---|",
    ]
    compiled = torch.compile(dit, dynamic=False)
    for B in (1, 4, 16):
        x = torch.randn(B, cfg.num_frames, cfg.num_views, cfg.in_channels, cfg.latent_height, cfg.latent_width)
        a, t = torch.randn(B, cfg.num_frames - cfg.get("context_frames", 1), cfg.action_dim), torch.full((B,), 500)
        kw = {}  # the per-frame inputs a model trained with them reads (end-effector/robot maps, reprojection grids)
        if dit.map_channels:
            kw["maps"] = torch.rand(B, cfg.num_frames, cfg.num_views, dit.map_channels, *x.shape[-2:])
        if dit.reprojects:
            kw["reproject"] = torch.rand(B, cfg.num_frames, cfg.num_views, *x.shape[-2:], 2) * 2.4 - 1.2
        with torch.inference_mode():
            err = (compiled(x, t, a, **kw) - dit(x, t, a, **kw)).abs().max().item()
        if err > 1e-3:
            raise RuntimeError(f"compiled DiT differs from eager by {err:.2e} at batch {B}")
        for mode in ("fp32 eager", "fp32 compiled", "bf16 autocast eager"):
            fn = compiled if mode == "fp32 compiled" else dit
            with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=mode.startswith("bf16")):
                med = median_time(lambda x=x, a=a, t=t, fn=fn, kw=kw: fn(x, t, a, **kw), args.repeats)
            gf = dit.flops_per_sample() * B / med / 1e9
            lines.append(f"| {B} | {mode} | {med * 1e3:.0f} | {gf:.1f} | {gf / fp32_peak:.0%} |")

    ds = LeRobotV3Dataset(args.data)
    ep = next(e for e in range(len(ds)) if int(ds.episodes[e]["length"]) >= 16)
    first = {c: ds.video(ep, c)[0] for c in wm.cameras}
    arr = ds.arrays(ep)
    chunk = arr["action"][:15]
    steps_list = [int(s) for s in args.steps.split(",")]
    batches = [int(b) for b in args.batches.split(",")]
    precisions = args.precisions.split(",")
    head = "| sampler steps | precision | " + " | ".join(f"view-frames/s at batch {b}" for b in batches)
    lines += [
        "",
        f"### Generation ({args.sampler}, one round of 15 frames × {len(wm.cameras)} views, all decoded)",
        "",
        head + " | PSNR step 15 (dB) | PSNR 3-round rollout (dB) | SSIM rollout | object IoU rollout |",
        "|---" * (len(batches) + 6) + "|",
    ]
    base = None
    for steps, precision in [(st, pr) for st in steps_list for pr in precisions]:
        wm.with_precision(precision)
        rates = []
        for B in batches:

            def one_round(B=B, steps=steps):
                st = wm.start([first] * B, [arr["observation.state"][0]] * B, list(range(B)))
                wm.step(st, [chunk] * B, steps=steps, sampler=args.sampler)

            med = median_time(one_round, max(1, args.repeats - 1))
            rates.append(B * 15 * len(wm.cameras) / med)
        fc = FidelityConfig(
            data=args.data,
            out="",
            model=args.model,
            precision=precision,
            rounds=3,
            episodes=args.episodes,
            sampler=args.sampler,
            steps=steps,
            batch_size=8,
        )
        s = summarise(evaluate(wm, ds, fc, progress=False)["rows"], wm.cameras, wm.round_len, 3)
        base = base or s
        lines.append(
            f"| {steps} | {precision} | "
            + " | ".join(f"{r:.1f}" for r in rates)
            + f" | {s['psnr_model_step15']:.2f} | {s['psnr_model_rollout']:.2f} | {s['ssim_model_rollout']:.3f} | "
            f"{s['objects_model_rollout']:.3f} |"
        )
    lines += [
        "",
        f"Baselines on the same {base['episodes']} held-out episodes: repeat-the-first-frame PSNR "
        f"{base['psnr_repeat_step15']:.2f} dB at step 15 and {base['psnr_repeat_rollout']:.2f} dB over the "
        f"rollout; the VAE's own reconstruction {base['psnr_vae_rollout']:.2f} dB (the ceiling).",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
