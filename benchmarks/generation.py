"""Twin data-generation throughput: rendered view-frames per second, per process and in total.

Runs the real generator (scripted experts, MuJoCo physics, EGL rendering, H.264 encoding, parquet) on a fresh
folder for each worker count, side by side in one run, and writes the table into BENCHMARKS.md.

    python -m benchmarks.generation --episodes 8 --write BENCHMARKS.md
"""

from __future__ import annotations

import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

from benchmarks.common import add_write, parser, write_section

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--episodes", type=int, default=8, help="episodes per run")
    ap.add_argument("--task", default="pick_place_red")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--image-size", default="96x96")
    ap.add_argument("--repeats", type=int, default=2, help="runs per worker count (median reported)")
    add_write(ap, "BENCHMARKS.md to update")
    args = ap.parse_args()

    from echoarena.twin.generate import GenerateConfig, generate

    h, w = (int(v) for v in args.image_size.split("x"))
    rows = []
    for workers in (int(v) for v in args.workers.split(",")):
        totals, per_proc, walls = [], [], []
        for rep in range(args.repeats):
            out = Path(tempfile.mkdtemp(prefix="echoarena-bench-")) / "ds"
            s = generate(
                GenerateConfig(
                    tasks=(args.task,),
                    episodes=args.episodes,
                    out=out,
                    workers=workers,
                    image_size=(h, w),
                    seed=100 * rep,
                ),
                progress=False,
            )
            shutil.rmtree(out.parent)
            totals.append(s["view_frames_per_second_total"])
            per_proc.append(s["view_frames_per_second_per_process"])
            walls.append(s["wall_seconds"])
        rows.append((workers, statistics.median(totals), statistics.median(per_proc), statistics.median(walls)))
        print(rows[-1], file=sys.stderr)
    body = [
        f"Task `{args.task}`, {args.episodes} episodes per run ({h}x{w}, 2 views, H.264), median of "
        f"{args.repeats} runs. *Total* counts wall time from pool start to the last commit (process start-up "
        "included); *per process* divides by the time workers spent inside episodes.",
        "",
        "| workers | view-frames/s total | view-frames/s per process | wall s |",
        "|---|---|---|---|",
    ]
    body += [f"| {r[0]} | {r[1]:.1f} | {r[2]:.1f} | {r[3]:.1f} |" for r in rows]
    text = "\n".join(body)
    print(text)
    if args.write:
        cmd = "python -m benchmarks.generation " + " ".join(a for a in sys.argv[1:])
        write_section(args.write, "generation", "## Twin data generation\n\n" + text, cmd)


if __name__ == "__main__":
    main()
