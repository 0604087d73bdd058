"""How often each bootstrap interval of ``echoarena.metrics.rank_agreement`` covers the true Pearson and MMRV, in
simulated arenas whose true success rates are known.

    python -m benchmarks.interval_coverage [--scenario headline small perfect noisy] [--runs 400] [--boot 1000]
                                           [--methods basic percentile]

Each run draws every policy's twin and arena trials from the true rates, computes the intervals, and checks whether
the metric of the true rates lies inside. Misses are split by side ("below": the truth under the interval).
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.common import parser
from echoarena.metrics import INTERVAL_METHODS, mmrv, pearson, rank_agreement

REAL = np.array([0.02, 0.05, 0.08, 0.1, 0.15, 0.25, 0.35, 0.45, 0.6, 0.7, 0.8, 0.9])
DISTORTED = np.clip(
    0.7 * REAL + 0.08 + np.array([0.05, -0.02, 0.1, -0.05, 0.08, -0.1, 0.1, -0.05, 0.0, 0.1, -0.1, 0.05]), 0, 1
)
# name → (true twin rates, true arena rates, twin trials per policy, arena trials per policy)
SCENARIOS = {
    "headline": (REAL, DISTORTED, 48, 28),  # 12 policies, the headline's counts (~58% of 48 decided)
    "noisy": (REAL, DISTORTED, 48, 12),
    "perfect": (REAL, REAL, 48, 28),
    "small": (np.array([0.1, 0.3, 0.5, 0.7, 0.9]), np.array([0.2, 0.15, 0.5, 0.6, 0.8]), 40, 20),
}


def coverage(scenario: str, method: str, runs: int, n_boot: int, seed: int = 123) -> dict[str, dict]:
    r, s, nr, ns = SCENARIOS[scenario]
    truth = {"pearson": pearson(r, s), "mmrv": mmrv(r, s)}
    rng = np.random.default_rng(seed)
    out = {k: {"hits": 0, "below": 0, "above": 0, "width": [], "defined": 0} for k in truth}
    for run in range(runs):
        real = [rng.random(nr) < p for p in r]
        proxy = [rng.random(ns) < p for p in s]
        ra = rank_agreement(real, proxy, n_boot=n_boot, seed=run, method=method, noise_floor_sims=0)
        for k, t in truth.items():
            lo, hi = ra.intervals[k]
            if np.isnan(lo):
                continue
            o = out[k]
            o["defined"] += 1
            o["hits"] += lo <= t <= hi
            o["below"] += t < lo
            o["above"] += t > hi
            o["width"].append(hi - lo)
    return {
        k: {"truth": truth[k], **v, "width": float(np.mean(v["width"])) if v["width"] else None} for k, v in out.items()
    }


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--scenario", nargs="+", choices=list(SCENARIOS), default=list(SCENARIOS))
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--boot", type=int, default=1000)
    ap.add_argument("--methods", nargs="+", choices=INTERVAL_METHODS, default=["basic", "percentile"])
    args = ap.parse_args()
    print("| scenario | method | metric | truth | coverage | truth below / above | mean width | seconds |")
    print("|---|---|---|---|---|---|---|---|")
    for sc in args.scenario:
        for m in args.methods:
            t0 = time.perf_counter()
            res = coverage(sc, m, args.runs, args.boot)
            dt = time.perf_counter() - t0
            for k, v in res.items():
                cov = v["hits"] / v["defined"] if v["defined"] else float("nan")
                print(
                    f"| {sc} | {m} | {k} | {v['truth']:.3f} | {cov:.3f} (of {v['defined']}) | {v['below']} / "
                    f"{v['above']} | {v['width']:.3f} | {dt:.0f} |"
                )


if __name__ == "__main__":
    main()
