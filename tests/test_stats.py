"""Paired comparison of evaluations (warpcrowd/stats.py) against values computed by hand."""
import math

import numpy as np
import pytest

from warpcrowd import stats


def test_mcnemar_exact_matches_hand_binomial():
    # 0 : 5 discordant -> 2 * 0.5^5
    assert stats.mcnemar_exact_p(0, 5) == pytest.approx(0.0625)
    # 2 : 8 -> 2 * (C(10,0) + C(10,1) + C(10,2)) / 2^10 = 2 * 56 / 1024
    assert stats.mcnemar_exact_p(8, 2) == pytest.approx(112 / 1024)
    assert stats.mcnemar_exact_p(5, 5) == 1.0 and stats.mcnemar_exact_p(0, 0) == 1.0
    with pytest.raises(ValueError, match="discordant"):
        stats.mcnemar_exact_p(-1, 3)


def test_mcnemar_exact_holds_past_a_thousand_discordant_trials():
    # 900 : 1100 (n = 2000, past the float 2.0 ** n range): the normal approximation with continuity correction,
    # 2 * Phi(-(|a - b| - 1) / sqrt(n)), is within 2 % of the exact tail at this n
    z = (1100 - 900 - 1) / math.sqrt(2000)
    normal = math.erfc(z / math.sqrt(2.0))
    assert stats.mcnemar_exact_p(900, 1100) == pytest.approx(normal, rel=0.02)
    assert stats.mcnemar_exact_p(1000, 1000) == 1.0
    assert stats.mcnemar_exact_p(0, 3000) == 0.0      # 2 / 2^3000 is below the smallest float


def test_sign_flip_p_counts_sign_patterns_by_hand():
    # +1, +2, +3: only the two patterns of one sign reach |sum| = 6 -> 2 / 8
    assert stats.sign_flip_p([1.0, 2.0, 3.0]) == pytest.approx(0.25)
    # +3, +1, +1: |sum| >= 5 for +++ and --- only; |sum| >= 3 adds the four patterns that flip one of the 1s
    assert stats.sign_flip_p([3.0, 1.0, 1.0]) == pytest.approx(0.25)
    assert stats.sign_flip_p([3.0, 1.0, -1.0]) == pytest.approx(6 / 8)
    assert stats.sign_flip_p([0.014, -0.011]) == 1.0          # a tie of signs: every pattern is as far
    assert stats.sign_flip_p([0.5] * 4) == pytest.approx(2 / 16)  # the floor of four pairs
    with pytest.raises(ValueError, match="1 to 16"):
        stats.sign_flip_p([])


def test_bootstrap_interval_of_a_constant_difference_is_that_difference():
    a, b = np.ones(50), np.zeros(50)
    assert stats.paired_bootstrap_ci(a, b) == (1.0, 1.0)
    # half the pairs differ by one: the mean difference is 0.5 and its bootstrap sd is sqrt(0.25 / n)
    a = np.array([1.0, 0.0] * 200)
    lo, hi = stats.paired_bootstrap_ci(a, np.zeros(400), n_boot=4000)
    half = 1.96 * math.sqrt(0.25 / 400)
    assert lo == pytest.approx(0.5 - half, abs=0.01) and hi == pytest.approx(0.5 + half, abs=0.01)


def _trials(successes, seed=0, bin_="=1.0"):
    return [{"seed": seed, "trial": i, "bin": bin_, "density": 1.0, "layout": i % 3, "episode": i,
             "rng_key": 1000 + i, "success": s} for i, s in enumerate(successes)]


def test_compare_counts_discordant_pairs_per_bin():
    a = _trials([True] * 30 + [False] * 10)
    b = _trials([True] * 24 + [False] * 6 + [True] * 2 + [False] * 8)
    r = stats.compare(a, b)["=1.0"]
    # A wins trials 24-29 (6), B wins 30-31 (2)
    assert (r["n"], r["a_only"], r["b_only"]) == (40, 6, 2)
    assert r["diff"] == pytest.approx(30 / 40 - 26 / 40)
    assert r["mcnemar_p"] == pytest.approx(stats.mcnemar_exact_p(6, 2))
    assert r["ci95"][0] <= r["diff"] <= r["ci95"][1]


def test_compare_refuses_different_protocols():
    a, b = _trials([True] * 4), _trials([True] * 4)
    b[2]["rng_key"] = 7
    with pytest.raises(ValueError, match="rng_key"):
        stats.compare(a, b)
    with pytest.raises(ValueError, match="no partner"):
        stats.compare(a, _trials([True] * 4, seed=1))
