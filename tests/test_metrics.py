"""Evaluation metrics against hand-computed values."""

import math

import numpy as np
import pytest

from echoarena.metrics import kendall, mmrv, pearson, rank_agreement, spearman, wilson


def test_wilson_hand_computed():
    # 8/10 at z = 1.96: centre (0.8 + 0.19208)/1.38416 = 0.71669, half 0.18649 → [0.4902, 0.9433]
    p, lo, hi = wilson(8, 10)
    assert p == 0.8 and lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    p, lo, hi = wilson(0, 50)
    assert p == 0.0 and lo == 0.0 and hi == pytest.approx(0.0713, abs=1e-4)
    assert math.isnan(wilson(0, 0)[0])
    with pytest.raises(ValueError, match="successes"):
        wilson(5, 3)
    # The rate always lies inside its own interval, exactly at 0 and n (4/4 once gave hi = 1 − 1e-16, and the
    # report's error bars then had a negative length).
    for n in range(1, 60):
        for k in range(n + 1):
            p, lo, hi = wilson(k, n)
            assert lo <= p <= hi, (k, n)
        assert wilson(n, n)[2] == 1.0 and wilson(0, n)[1] == 0.0


def test_correlations_hand_computed():
    r, s = [0.1, 0.4, 0.5, 0.9], [0.2, 0.3, 0.6, 0.7]
    # By hand: means .475 and .45; dr = (-.375, -.075, .025, .425), ds = (-.25, -.15, .15, .25);
    # Σdr·ds = .215, Σdr² = .3275, Σds² = .17 → r = .215 / √(.3275 · .17) = 0.91119
    assert pearson(r, s) == pytest.approx(0.215 / math.sqrt(0.3275 * 0.17))
    assert spearman(r, s) == pytest.approx(1.0)
    assert kendall(r, s) == pytest.approx(1.0)
    assert kendall([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    # One tie in real: pairs (1,2) tied in R → τ-b = (5 - 0) / sqrt(5 * 6)
    assert kendall([0.1, 0.1, 0.5, 0.9], [0.1, 0.2, 0.5, 0.9]) == pytest.approx(5 / math.sqrt(30))
    assert spearman([0.1, 0.1, 0.5], [0.3, 0.2, 0.9]) == pytest.approx(pearson([1.5, 1.5, 3], [2, 1, 3]))


def test_mmrv_uses_the_real_gap_and_its_argument_order():
    real, proxy = [0.9, 0.5, 0.1], [0.3, 0.4, 0.0]  # policy 0 and 1 swapped in the arena
    # i=0: j=1 violates, |0.9-0.5| = 0.4; i=1: j=0 violates, 0.4; i=2: none → 0.8 / 3
    assert mmrv(real, proxy) == pytest.approx(0.8 / 3)
    # Swapping the arguments weighs the same violation by the proxy gap |0.3-0.4| = 0.1 instead.
    assert mmrv(proxy, real) == pytest.approx(0.2 / 3)
    assert mmrv(real, real) == 0.0


def test_rank_agreement_reports_points_counts_nan_share_and_noise_floor():
    rng = np.random.default_rng(0)
    rates = [0.1, 0.3, 0.5, 0.7, 0.9]
    real = [rng.random(50) < p for p in rates]
    proxy = [rng.random(12) < p for p in rates]
    ra = rank_agreement(real, proxy, n_boot=300)
    assert ra.policies == 5 and ra.trials_real == 250 and ra.trials_proxy == 60
    r, s = [np.mean(x) for x in real], [np.mean(x) for x in proxy]
    assert ra.pearson == pytest.approx(pearson(r, s)) and ra.mmrv == pytest.approx(mmrv(r, s))
    assert ra.nan_fraction == {"pearson": 0.0, "spearman": 0.0, "kendall": 0.0, "mmrv": 0.0}
    floor = ra.noise_floor
    assert set(floor) == {"pearson", "mmrv"}
    assert floor["pearson"]["lo"] <= floor["pearson"]["median"] <= floor["pearson"]["hi"] <= 1
    assert 0 <= floor["mmrv"]["lo"] <= floor["mmrv"]["median"] <= floor["mmrv"]["hi"]
    d = ra.to_dict()
    assert d["interval_method"] == "basic" and d["noise_floor"] == floor and d["bootstrap"] == 300
    with pytest.raises(ValueError, match=r"proxy_outcomes\[1\]: policy 1 has no trials"):
        rank_agreement([[1, 0], [0, 1]], [[1], []])
    with pytest.raises(ValueError, match=r"real_outcomes\[0\]\[1\]: .*stratum 1"):
        rank_agreement([[[1, 0], []], [[1], [0]]], [[1], [0]])
    dbl = rank_agreement(real, proxy, n_boot=200, method="double", inner=50, noise_floor_sims=0)
    for k in ("pearson", "mmrv"):  # the calibrated interval exists (on MMRV's few values it may equal the basic one)
        lo, hi = dbl.intervals[k]
        assert -1 <= lo < hi <= 1
    assert dbl.intervals["pearson"] != ra.intervals["pearson"]  # calibrated tail levels move the bounds
    with pytest.raises(ValueError, match="method 'bca'"):
        rank_agreement(real, proxy, method="bca")


def test_batched_metrics_equal_the_scalar_ones():
    from echoarena.metrics import batched_metrics

    rng = np.random.default_rng(1)
    r, s = rng.integers(0, 5, (300, 6)) / 4, rng.integers(0, 5, (300, 6)) / 4  # many ties
    r[:3], s[3:6] = 0.5, 0.1  # constant rows: the correlations are undefined there
    m = batched_metrics(r, s)
    for name, f in {"pearson": pearson, "spearman": spearman, "kendall": kendall, "mmrv": mmrv}.items():
        ref = np.array([f(a, b) for a, b in zip(r, s, strict=True)])
        assert np.array_equal(np.isnan(ref), np.isnan(m[name])), name
        np.testing.assert_allclose(m[name][~np.isnan(ref)], ref[~np.isnan(ref)], atol=1e-12, err_msg=name)
    assert np.isnan(m["pearson"]).any()  # the constant rows are there and undefined


def test_strata_are_weighted_equally():
    # task A: 8 trials, all successes; task B: 2 trials, none. Equal weight → 0.5, not the pooled 0.8.
    ra = rank_agreement(
        [[[1] * 8, [0] * 2], [[0] * 4, [0] * 4], [[1] * 4, [1] * 4]],
        [[[1] * 8, [0] * 2], [[0] * 4, [0] * 4], [[1] * 4, [1] * 4]],
        n_boot=50,
    )
    assert ra.pearson == pytest.approx(1.0) and ra.trials_real == 26


def test_nan_resamples_are_counted_and_an_interval_they_could_move_is_undefined():
    # policy 0 has two arena trials (0 and 1): a quarter of resamples make all arena rates 0, where Pearson is undefined
    real = [[1, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]]
    proxy = [[0, 1], [0], [0]]
    ra = rank_agreement(real, proxy, n_boot=2000, noise_floor_sims=0)
    assert not math.isnan(ra.pearson)
    assert ra.nan_fraction["pearson"] == pytest.approx(0.25, abs=0.04)
    assert all(math.isnan(x) for x in ra.intervals["pearson"])  # > 2.5% NaN: either tail could hide in it
    assert ra.nan_fraction["mmrv"] == 0 and not math.isnan(ra.intervals["mmrv"][0])  # MMRV is always defined


# A known arena: 12 policies, its rates a distorted copy of the twin's, 48 twin and 28 arena trials per policy (the
# headline's counts).
TRUE_REAL = np.array([0.02, 0.05, 0.08, 0.1, 0.15, 0.25, 0.35, 0.45, 0.6, 0.7, 0.8, 0.9])
TRUE_PROXY = np.clip(
    0.7 * TRUE_REAL + 0.08 + np.array([0.05, -0.02, 0.1, -0.05, 0.08, -0.1, 0.1, -0.05, 0.0, 0.1, -0.1, 0.05]), 0, 1
)


def _coverage(method: str, runs: int, n_boot: int, seed: int = 7) -> dict[str, float]:
    truth = {"pearson": pearson(TRUE_REAL, TRUE_PROXY), "mmrv": mmrv(TRUE_REAL, TRUE_PROXY)}
    rng = np.random.default_rng(seed)
    hits = {k: 0 for k in truth}
    for run in range(runs):
        real = [rng.random(48) < p for p in TRUE_REAL]
        proxy = [rng.random(28) < p for p in TRUE_PROXY]
        ra = rank_agreement(real, proxy, n_boot=n_boot, seed=run, method=method, noise_floor_sims=0)
        for k, t in truth.items():
            lo, hi = ra.intervals[k]
            hits[k] += lo <= t <= hi
    return {k: v / runs for k, v in hits.items()}


def test_interval_coverage_by_simulation_is_near_nominal():
    """400 simulated runs of a known arena: the basic interval covers the true Pearson near 95% of the time (binomial
    sd at 400 runs ≈ 0.011); the percentile interval it replaced misses most of the time (measured 0.32 / 0.48) —
    so this test fails if the interval regresses to it. MMRV's estimator jumps where two arena rates cross, and no
    bootstrap interval tried reached nominal on it (measured 0.86 here; the slower ``double`` 0.88), so its band is
    wider."""
    cov = _coverage("basic", runs=400, n_boot=400)
    assert 0.88 <= cov["pearson"] <= 0.99, cov
    assert 0.80 <= cov["mmrv"] <= 0.99, cov
    old = _coverage("percentile", runs=100, n_boot=400)
    assert old["pearson"] < 0.6 and old["mmrv"] < 0.7, old


def test_noise_floor_is_what_a_perfect_arena_scores():
    """Perfect arenas (arena rates = twin rates) simulated directly: their Pearson and MMRV fall in the noise floor's
    range as often as it claims, and its median is theirs."""
    from echoarena.metrics import noise_floor

    rng = np.random.default_rng(3)
    draws = [([rng.random(48) < p for p in TRUE_REAL], [rng.random(28) < p for p in TRUE_REAL]) for _ in range(300)]
    scores = np.array(
        [
            (pearson([x.mean() for x in a], [x.mean() for x in b]), mmrv([x.mean() for x in a], [x.mean() for x in b]))
            for a, b in draws
        ]
    )
    floors = [noise_floor(a, [28] * 12, sims=400, seed=i) for i, (a, _) in enumerate(draws[:60])]
    for j, k in enumerate(("pearson", "mmrv")):
        med = np.median([f[k]["median"] for f in floors])
        assert abs(med - np.median(scores[:, j])) < (0.03 if k == "pearson" else 0.02), (k, med)
        inside = np.mean([f[k]["lo"] <= s <= f[k]["hi"] for f, s in zip(floors, scores[:60, j], strict=True)])
        assert inside >= 0.85, (k, inside)
    # not a perfect score: with these counts sampling alone costs Pearson and MMRV something
    assert np.median(scores[:, 0]) < 0.99 and np.median(scores[:, 1]) > 0.005
    with pytest.raises(ValueError, match="proxy_trials"):
        noise_floor([[1, 0], [0, 1]], [3])


def test_bradley_terry_matches_hand_computed_strengths():
    from echoarena.metrics import bradley_terry, paired_wins

    # two policies, A won 3 of the 4 decided pairs: the MLE is p_A / p_B = 3
    s = bradley_terry(np.array([[0, 3], [1, 0]]), prior=0)
    assert abs(np.exp(s[0] - s[1]) - 3.0) < 1e-9 and abs(s.mean()) < 1e-12
    # a policy that never lost still gets a finite strength with the prior, and is ranked first
    s = bradley_terry(np.array([[0, 5, 5], [0, 0, 2], [0, 1, 0]]))
    assert np.isfinite(s).all() and s.argmax() == 0 and s[1] > s[2]
    names, w = paired_wins({"a": {("t", 0): 1, ("t", 1): 1, ("t", 2): 0}, "b": {("t", 0): 0, ("t", 1): 1, ("t", 9): 0}})
    assert names == ["a", "b"] and w.tolist() == [[0, 1], [0, 0]]  # seed 1 is a tie; seeds 2 and 9 are not shared
    with pytest.raises(ValueError, match="square"):
        bradley_terry(np.zeros((2, 3)))
