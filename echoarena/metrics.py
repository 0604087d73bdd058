"""Policy-evaluation metrics: success rates with Wilson intervals, and how well an arena ranks policies.

Argument order everywhere is ``(real, proxy)``: ``real`` are the ground-truth success rates R (the twin), ``proxy``
the arena's S (a world model). MMRV follows SimplerEnv's definition — the penalty of a mis-ranked pair is the gap
in *real* rates — and is written so that swapping the arguments is a visible mistake, not a silent one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "wilson",
    "pearson",
    "spearman",
    "kendall",
    "mmrv",
    "RankAgreement",
    "rank_agreement",
    "paired_wins",
    "bradley_terry",
]


def wilson(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float, float]:
    """Rate and Wilson score interval ``(p, lo, hi)``; ``(nan, 0, 1)`` with no trials."""
    if trials < 0 or successes < 0 or successes > trials:
        raise ValueError(f"wilson: need 0 ≤ successes ≤ trials, got {successes}/{trials}")
    if trials == 0:
        return float("nan"), 0.0, 1.0
    p = successes / trials
    den = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / den
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / den
    # At 0 or n successes the bound is 0 or 1 exactly; floating point would put it a hair inside (1 − 1e-16), and
    # the rate would fall outside its own interval.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == trials else min(1.0, centre + half)
    return p, lo, hi


def _pair(real, proxy) -> tuple[np.ndarray, np.ndarray]:
    r, s = np.asarray(real, np.float64), np.asarray(proxy, np.float64)
    if r.shape != s.shape or r.ndim != 1:
        raise ValueError(f"real and proxy must be 1-D of the same length, got {r.shape} and {s.shape}")
    if len(r) < 2:
        raise ValueError("rank agreement needs at least two policies")
    return r, s


def pearson(real, proxy) -> float:
    r, s = _pair(real, proxy)
    if r.std() == 0 or s.std() == 0:
        return float("nan")
    return float(np.corrcoef(r, s)[0, 1])


def _ranks(x: np.ndarray) -> np.ndarray:
    """Average ranks (ties share the mean of their positions), 1-based."""
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(1, len(x) + 1)
    for v in np.unique(x):
        m = x == v
        ranks[m] = ranks[m].mean()
    return ranks


def spearman(real, proxy) -> float:
    r, s = _pair(real, proxy)
    return pearson(_ranks(r), _ranks(s))


def kendall(real, proxy) -> float:
    """Kendall's τ-b (tie-corrected)."""
    r, s = _pair(real, proxy)
    n = len(r)
    conc = disc = ties_r = ties_s = 0
    for i in range(n):
        for j in range(i + 1, n):
            dr, ds = np.sign(r[i] - r[j]), np.sign(s[i] - s[j])
            if dr == 0 and ds == 0:
                continue
            if dr == 0:
                ties_r += 1
            elif ds == 0:
                ties_s += 1
            elif dr == ds:
                conc += 1
            else:
                disc += 1
    den = math.sqrt((conc + disc + ties_r) * (conc + disc + ties_s))
    return float("nan") if den == 0 else (conc - disc) / den


def mmrv(real, proxy) -> float:
    """Mean maximum rank violation: (1/N) Σ_i max_j |R_i − R_j| · 1[(S_i > S_j) ≠ (R_i > R_j)]."""
    r, s = _pair(real, proxy)
    n = len(r)
    total = 0.0
    for i in range(n):
        worst = 0.0
        for j in range(n):
            if i != j and (s[i] > s[j]) != (r[i] > r[j]):
                worst = max(worst, abs(r[i] - r[j]))
        total += worst
    return total / n


@dataclass
class RankAgreement:
    pearson: float
    spearman: float
    kendall: float
    mmrv: float
    intervals: dict[str, tuple[float, float]]  # 95% bootstrap interval per metric
    policies: int
    trials_real: int
    trials_proxy: int

    def to_dict(self) -> dict:
        return {
            **{
                k: getattr(self, k)
                for k in ("pearson", "spearman", "kendall", "mmrv", "policies", "trials_real", "trials_proxy")
            },
            "intervals": {k: list(v) for k, v in self.intervals.items()},
        }


def rank_agreement(
    real_outcomes: list[np.ndarray], proxy_outcomes: list[np.ndarray], n_boot: int = 2000, seed: int = 0
) -> RankAgreement:
    """Metrics on per-policy success rates plus bootstrap intervals that resample trials within each policy.

    ``real_outcomes[i]`` / ``proxy_outcomes[i]``: the 0/1 (or partial-credit) outcomes of policy ``i``'s trials.
    """
    if len(real_outcomes) != len(proxy_outcomes):
        raise ValueError(f"{len(real_outcomes)} policies with real outcomes, {len(proxy_outcomes)} with proxy ones")
    R = [np.asarray(x, np.float64) for x in real_outcomes]
    S = [np.asarray(x, np.float64) for x in proxy_outcomes]
    for i, (a, b) in enumerate(zip(R, S, strict=True)):
        if len(a) == 0 or len(b) == 0:
            raise ValueError(f"policy {i} has no trials in {'real' if len(a) == 0 else 'proxy'} outcomes")
    r, s = np.array([x.mean() for x in R]), np.array([x.mean() for x in S])
    fns = {"pearson": pearson, "spearman": spearman, "kendall": kendall, "mmrv": mmrv}
    rng = np.random.default_rng(seed)
    boot: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(n_boot):
        rb = np.array([x[rng.integers(len(x), size=len(x))].mean() for x in R])
        sb = np.array([x[rng.integers(len(x), size=len(x))].mean() for x in S])
        for k, f in fns.items():
            v = f(rb, sb)
            if not math.isnan(v):
                boot[k].append(v)
    iv = {
        k: (float(np.percentile(v, 2.5)), float(np.percentile(v, 97.5))) if v else (float("nan"),) * 2
        for k, v in boot.items()
    }
    return RankAgreement(
        pearson(r, s),
        spearman(r, s),
        kendall(r, s),
        mmrv(r, s),
        iv,
        len(R),
        sum(len(x) for x in R),
        sum(len(x) for x in S),
    )


def paired_wins(outcomes: dict[str, dict[tuple, float]]) -> tuple[list[str], np.ndarray]:
    """A/B on identical seeds: ``outcomes[policy][(task, seed)]`` → (names, wins) with ``wins[i, j]`` the episodes
    policy i succeeded in where j, from the same initial scene, did not (ties — both or neither — carry no
    information about the order and are left out, as in pairwise-preference arenas)."""
    names = sorted(outcomes)
    n = len(names)
    wins = np.zeros((n, n))
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if i == j:
                continue
            shared = outcomes[a].keys() & outcomes[b].keys()
            wins[i, j] = sum(outcomes[a][k] > outcomes[b][k] for k in shared)
    return names, wins


def bradley_terry(wins: np.ndarray, prior: float = 0.5, iters: int = 10_000, tol: float = 1e-10) -> np.ndarray:
    """Bradley–Terry strengths (log scale, mean 0) from a wins matrix, by Hunter's (2004) MM updates.

    ``prior`` adds that many virtual wins each way between every pair, so a policy that never lost (or never won)
    gets a finite strength and the fit exists for any data.
    """
    W = np.asarray(wins, np.float64)
    n = W.shape[0]
    if W.shape != (n, n):
        raise ValueError(f"wins must be square, got {list(W.shape)}")
    if (W < 0).any():
        raise ValueError("wins must be non-negative counts")
    W = W + prior * (1 - np.eye(n))
    games = W + W.T
    p = np.ones(n)
    for _ in range(iters):
        denom = (games / (p[:, None] + p[None, :])).sum(axis=1)
        new = W.sum(axis=1) / denom
        new /= np.exp(np.log(new).mean())
        if np.abs(new - p).max() < tol:
            p = new
            break
        p = new
    return np.log(p)
