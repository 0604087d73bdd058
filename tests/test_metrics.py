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


def test_rank_agreement_bootstrap_brackets_the_point():
    rng = np.random.default_rng(0)
    rates = [0.1, 0.3, 0.5, 0.7, 0.9]
    real = [rng.random(50) < p for p in rates]
    proxy = [rng.random(12) < p for p in rates]
    ra = rank_agreement(real, proxy, n_boot=300)
    assert ra.policies == 5 and ra.trials_real == 250 and ra.trials_proxy == 60
    lo, hi = ra.intervals["pearson"]
    assert lo <= ra.pearson <= hi and 0 <= ra.mmrv <= 1
    with pytest.raises(ValueError, match="no trials"):
        rank_agreement([[1, 0], []], [[1], [0]])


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
