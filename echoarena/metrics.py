"""Policy-evaluation metrics: success rates with Wilson intervals, and how well an arena ranks policies.

Argument order everywhere is ``(real, proxy)``: ``real`` are the ground-truth success rates R (the twin), ``proxy``
the arena's S (a world model). MMRV follows SimplerEnv's definition — the penalty of a mis-ranked pair is the gap
in *real* rates — and is written so that swapping the arguments is a visible mistake, not a silent one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "wilson",
    "pearson",
    "spearman",
    "kendall",
    "mmrv",
    "RankAgreement",
    "rank_agreement",
    "noise_floor",
    "batched_metrics",
    "pooled_rates",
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
    """Pearson's r; NaN when either side is constant (to rounding: ``[0.1] * 6`` has a std of 1e-17, not 0)."""
    r, s = _pair(real, proxy)
    return float(_pearson_b(r[None], s[None])[0])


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
    return float(total / n)


METRICS = ("pearson", "spearman", "kendall", "mmrv")
INTERVAL_METHODS = ("basic", "double", "percentile")


def _pearson_b(r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Pearson's r of each row pair of two (B, n) arrays; NaN where either row is constant (as ``pearson``)."""
    rc, sc = r - r.mean(1, keepdims=True), s - s.mean(1, keepdims=True)
    vr, vs = (rc * rc).sum(1), (sc * sc).sum(1)
    const = (vr <= 1e-24 * r.shape[1]) | (vs <= 1e-24 * r.shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (rc * sc).sum(1) / np.sqrt(vr * vs)
    out[const] = np.nan
    return np.clip(out, -1.0, 1.0)


def _ranks_b(x: np.ndarray) -> np.ndarray:
    """Average ranks (1-based, ties share their mean) along each row of a (B, n) array."""
    less = (x[:, None, :] < x[:, :, None]).sum(2)
    equal = (x[:, None, :] == x[:, :, None]).sum(2)
    return less + (equal + 1) / 2


def _kendall_b(r: np.ndarray, s: np.ndarray) -> np.ndarray:
    i, j = np.triu_indices(r.shape[1], 1)
    dr, ds = np.sign(r[:, i] - r[:, j]), np.sign(s[:, i] - s[:, j])
    den = np.sqrt((dr != 0).sum(1) * (ds != 0).sum(1))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (dr * ds).sum(1) / den
    out[den == 0] = np.nan
    return out


def _mmrv_b(r: np.ndarray, s: np.ndarray) -> np.ndarray:
    viol = (s[:, :, None] > s[:, None, :]) != (r[:, :, None] > r[:, None, :])
    return (np.abs(r[:, :, None] - r[:, None, :]) * viol).max(2).mean(1)


BATCHED = {
    "pearson": _pearson_b,
    "spearman": lambda r, s: _pearson_b(_ranks_b(r), _ranks_b(s)),
    "kendall": _kendall_b,
    "mmrv": _mmrv_b,
}


def batched_metrics(real: np.ndarray, proxy: np.ndarray) -> dict[str, np.ndarray]:
    """Every rank metric of each row pair of (B, n_policies) rate arrays at once (the bootstrap's inner loop)."""
    r, s = np.atleast_2d(np.asarray(real, np.float64)), np.atleast_2d(np.asarray(proxy, np.float64))
    if r.shape != s.shape:
        raise ValueError(f"real and proxy rates must have the same shape, got {r.shape} and {s.shape}")
    return {k: f(r, s) for k, f in BATCHED.items()}


Cells = list[list[np.ndarray]]


def _cells(outcomes, side: str) -> Cells:
    """Each policy's outcomes as strata (tasks): a flat sequence of outcomes is one stratum, a sequence of sequences
    is one per stratum. A policy's rate weighs its strata equally, so which trials were decided cannot change the
    task mix."""
    out: Cells = []
    for i, x in enumerate(outcomes):
        flat = isinstance(x, np.ndarray) or len(x) == 0 or np.ndim(x[0]) == 0
        strata = [np.asarray(x, np.float64)] if flat else [np.asarray(c, np.float64) for c in x]
        for j, c in enumerate(strata):
            if c.ndim != 1:
                raise ValueError(f"{side}_outcomes[{i}]: outcomes must be 1-D per stratum, got shape {list(c.shape)}")
            if len(c) == 0:
                where = f"{side}_outcomes[{i}]" + (f"[{j}]" if not flat else "")
                raise ValueError(
                    f"{where}: policy {i} has no trials in {side} outcomes"
                    + ("" if flat else f" for stratum {j}")
                    + "; leave the policy out (an equal-weight rate needs every stratum)"
                )
        out.append(strata)
    return out


def pooled_rates(cells: Cells) -> np.ndarray:
    """Per policy: the mean over its strata of each stratum's mean outcome."""
    return np.array([np.mean([c.mean() for c in strata]) for strata in cells])


def _draw(cells: Cells, n_boot: int, rng: np.random.Generator, sizes: list[list[int]] | None = None) -> np.ndarray:
    """(n_boot, n_policies) pooled rates of resamples drawn with replacement within each stratum (of ``sizes``
    trials, default the stratum's own count). 0/1 strata draw a binomial, the same distribution, faster."""
    out = np.zeros((n_boot, len(cells)))
    for i, strata in enumerate(cells):
        for j, c in enumerate(strata):
            n = sizes[i][j] if sizes else len(c)
            if np.all((c == 0) | (c == 1)):
                out[:, i] += rng.binomial(n, c.mean(), size=n_boot) / n
            else:
                out[:, i] += c[rng.integers(len(c), size=(n_boot, n))].mean(1)
        out[:, i] /= len(strata)
    return out


def _draw_double(cells: Cells, outer: int, inner: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Pooled rates of ``outer`` resamples (outer, n_policies) and of ``inner`` resamples of each of them
    (inner, outer, n_policies): the second level of an iterated bootstrap."""
    o = np.zeros((outer, len(cells)))
    i2 = np.zeros((inner, outer, len(cells)))
    for i, strata in enumerate(cells):
        for c in strata:
            n = len(c)
            if np.all((c == 0) | (c == 1)):
                p1 = rng.binomial(n, c.mean(), size=outer) / n
                p2 = rng.binomial(n, p1[None, :], size=(inner, outer)) / n
            else:
                x1 = c[rng.integers(n, size=(outer, n))]
                p1 = x1.mean(1)
                p2 = x1[np.arange(outer)[None, :, None], rng.integers(n, size=(inner, outer, n))].mean(-1)
            o[:, i] += p1 / len(strata)
            i2[:, :, i] += p2 / len(strata)
    return o, i2


def _calibrated_levels(
    points: dict[str, float], boot: dict[str, np.ndarray], i_r: np.ndarray, i_s: np.ndarray, alpha: float
) -> dict[str, tuple[float, float]]:
    """The double bootstrap: each outer resample plays the sample and the point plays the truth. ``u_b`` is where
    ``2·θ*_b − θ̂`` falls in resample b's own inner distribution; the basic interval misses θ̂ above when ``u_b`` is
    below its lower tail level and below when above its upper one, so the levels that miss α/2 each way are u's
    α/2 and 1 − α/2 quantiles."""
    inner, outer, n = i_r.shape
    out: dict[str, list[float]] = {k: [] for k in METRICS}
    chunk = max(1, 200_000 // inner)
    for a in range(0, outer, chunk):
        b = min(outer, a + chunk)
        m = batched_metrics(i_r[:, a:b].reshape(-1, n), i_s[:, a:b].reshape(-1, n))
        for k in METRICS:
            v = m[k].reshape(inner, b - a)
            t = 2 * boot[k][a:b] - points[k]
            ok = np.isfinite(v)
            cnt = ok.sum(0)
            u = ((v < t) & ok).sum(0) + 0.5 * ((v == t) & ok).sum(0)
            keep = np.isfinite(t) & (cnt > 0)
            out[k] += list(u[keep] / cnt[keep])
    return {
        k: tuple(float(x) for x in np.quantile(v, [alpha / 2, 1 - alpha / 2])) if v else (float("nan"),) * 2
        for k, v in out.items()
    }


def _interval(
    point: float,
    boot: np.ndarray,
    method: str,
    alpha: float,
    bounds: tuple[float, float],
    levels: tuple[float, float] | None = None,
) -> tuple[float, float]:
    """A (1 − alpha) interval from finite bootstrap values ``boot`` around ``point`` (``levels``: the double
    bootstrap's calibrated tail levels for the basic interval)."""
    lo_q, hi_q = alpha / 2, 1 - alpha / 2
    if method == "double":
        if levels is None or not all(np.isfinite(levels)):
            return float("nan"), float("nan")
        q_lo, q_hi = np.quantile(boot, list(levels))
        lo, hi = 2 * point - q_hi, 2 * point - q_lo
    elif method == "percentile":
        lo, hi = np.quantile(boot, [lo_q, hi_q])
    elif method == "basic":
        q_lo, q_hi = np.quantile(boot, [lo_q, hi_q])
        lo, hi = 2 * point - q_hi, 2 * point - q_lo
    return float(np.clip(lo, *bounds)), float(np.clip(hi, *bounds))


METRIC_RANGE = {"pearson": (-1.0, 1.0), "spearman": (-1.0, 1.0), "kendall": (-1.0, 1.0), "mmrv": (0.0, 1.0)}


@dataclass
class RankAgreement:
    pearson: float
    spearman: float
    kendall: float
    mmrv: float
    intervals: dict[str, tuple[float, float]]  # (1 − alpha) bootstrap interval per metric (``method``)
    policies: int
    trials_real: int
    trials_proxy: int
    nan_fraction: dict[str, float] = field(default_factory=dict)  # share of resamples where the metric is undefined
    noise_floor: dict[str, dict[str, float]] = field(default_factory=dict)  # a perfect arena, same trial counts
    method: str = "basic"
    n_boot: int = 0

    def to_dict(self) -> dict:
        return {
            **{
                k: getattr(self, k)
                for k in ("pearson", "spearman", "kendall", "mmrv", "policies", "trials_real", "trials_proxy")
            },
            "intervals": {k: list(v) for k, v in self.intervals.items()},
            "interval_method": self.method,
            "bootstrap": self.n_boot,
            "bootstrap_nan_fraction": dict(self.nan_fraction),
            "noise_floor": {k: dict(v) for k, v in self.noise_floor.items()},
        }


def rank_agreement(
    real_outcomes,
    proxy_outcomes,
    n_boot: int = 2000,
    seed: int = 0,
    method: str = "basic",
    alpha: float = 0.05,
    noise_floor_sims: int | None = None,
    inner: int = 100,
) -> RankAgreement:
    """Metrics on per-policy success rates, with bootstrap intervals and the noise floor.

    ``real_outcomes[i]`` / ``proxy_outcomes[i]``: policy ``i``'s 0/1 (or partial-credit) trial outcomes, either one
    flat sequence or one sequence per task (stratum); a policy's rate is the mean of its strata's rates, each stratum
    weighted equally. The estimand is each metric of the policies' *true* rates.

    Intervals: trials are resampled within each (policy, stratum) on both sides. The percentile interval of those
    resamples sits off-centre (resampling adds a second round of trial noise, which pulls Pearson down and pushes
    MMRV up: in a simulated 12-policy arena it covered the true Pearson 32% of the time and MMRV 50% at 95%
    nominal), so the default ``basic`` interval reflects the resamples about the estimate (2θ̂ − q), which undoes
    that bias (simulated coverage 0.89–1.0 for Pearson over four arenas; 0.73–0.95 for MMRV, whose estimator jumps
    where two arena rates cross, so no bootstrap interval tried held it at nominal).
    ``double`` calibrates the basic interval's tail levels with a second bootstrap level (``inner`` resamples of each
    resample; ~10× slower, MMRV coverage 0.83 → 0.88 in the 12-policy simulation). ``tests/test_metrics.py`` checks
    coverage by simulation. NaN resamples (a side whose resampled rates are all equal has no correlation) are counted
    in ``nan_fraction`` and left out of the quantiles; when more than ``alpha / 2`` of them are NaN the dropped mass
    could hold a whole tail, so the interval is reported as undefined (NaN, NaN) instead.

    Noise floor (``noise_floor_sims`` simulations, default ``n_boot``; 0 skips it): what a *perfect* arena — arena
    rates equal to the twin's — would score with these trial counts, both sides simulated from the twin's per-stratum
    outcomes: median and central (1 − alpha) range of each metric. An arena can at best reach it; the gap between it
    and the perfect score (Pearson 1, MMRV 0) is sampling alone.
    """
    if method not in INTERVAL_METHODS:
        raise ValueError(f"method {method!r}: choose one of {INTERVAL_METHODS}")
    if len(real_outcomes) != len(proxy_outcomes):
        raise ValueError(f"{len(real_outcomes)} policies with real outcomes, {len(proxy_outcomes)} with proxy ones")
    R, S = _cells(real_outcomes, "real"), _cells(proxy_outcomes, "proxy")
    if len(R) < 2:
        raise ValueError("rank agreement needs at least two policies")
    r, s = pooled_rates(R), pooled_rates(S)
    points = {"pearson": pearson(r, s), "spearman": spearman(r, s), "kendall": kendall(r, s), "mmrv": mmrv(r, s)}
    rng = np.random.default_rng(seed)
    levels: dict[str, tuple[float, float]] = {}
    if method == "double":
        o_r, i_r = _draw_double(R, n_boot, inner, rng)
        o_s, i_s = _draw_double(S, n_boot, inner, rng)
        boot = batched_metrics(o_r, o_s)
        levels = _calibrated_levels(points, boot, i_r, i_s, alpha)
    else:
        boot = batched_metrics(_draw(R, n_boot, rng), _draw(S, n_boot, rng))
    iv: dict[str, tuple[float, float]] = {}
    nan_frac: dict[str, float] = {}
    for k in METRICS:
        v = boot[k]
        finite = v[np.isfinite(v)]
        nan_frac[k] = float(1 - len(finite) / len(v)) if len(v) else 1.0
        if math.isnan(points[k]) or nan_frac[k] > alpha / 2 or len(finite) < 2:
            iv[k] = (float("nan"), float("nan"))
        else:
            iv[k] = _interval(points[k], finite, method, alpha, METRIC_RANGE[k], levels.get(k))
    sims = n_boot if noise_floor_sims is None else noise_floor_sims
    floor = noise_floor(R, [[len(c) for c in strata] for strata in S], sims, seed + 1, alpha) if sims else {}
    return RankAgreement(
        points["pearson"],
        points["spearman"],
        points["kendall"],
        points["mmrv"],
        iv,
        len(R),
        sum(len(c) for strata in R for c in strata),
        sum(len(c) for strata in S for c in strata),
        nan_frac,
        floor,
        method,
        n_boot,
    )


def noise_floor(
    real_outcomes, proxy_trials: list[list[int]] | list[int], sims: int = 2000, seed: int = 0, alpha: float = 0.05
) -> dict[str, dict[str, float]]:
    """What a perfect arena scores with these trial counts: both sides drawn from the twin's own per-stratum
    outcomes (``proxy_trials[i][j]`` arena trials in policy i's stratum j; a flat count per policy for one stratum).
    Per metric: median, the central (1 − alpha) range and the share of simulations where it is undefined (left out)."""
    R = real_outcomes if _is_cells(real_outcomes) else _cells(real_outcomes, "real")
    sizes = [[int(n)] if np.ndim(n) == 0 else [int(x) for x in n] for n in proxy_trials]
    if len(sizes) != len(R) or any(len(a) != len(b) for a, b in zip(sizes, R, strict=False)):
        raise ValueError(
            "proxy_trials: need one count per policy and stratum of real_outcomes, got "
            f"{[len(a) for a in sizes]} for strata {[len(b) for b in R]}"
        )
    if any(n < 1 for a in sizes for n in a):
        raise ValueError(f"proxy_trials: every stratum needs at least one arena trial, got {sizes}")
    rng = np.random.default_rng(seed)
    m = batched_metrics(_draw(R, sims, rng), _draw(R, sims, rng, sizes))
    out = {}
    for k in ("pearson", "mmrv"):
        v = m[k][np.isfinite(m[k])]
        lo, med, hi = np.quantile(v, [alpha / 2, 0.5, 1 - alpha / 2]) if len(v) else (float("nan"),) * 3
        out[k] = {"median": float(med), "lo": float(lo), "hi": float(hi), "nan_fraction": 1 - len(v) / sims}
    return out


def _is_cells(x) -> bool:
    return isinstance(x, list) and all(isinstance(p, list) and all(isinstance(c, np.ndarray) for c in p) for p in x)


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
