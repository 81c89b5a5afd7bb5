"""Is method A better than method B in a density bin? Paired comparisons of 360-trial evaluations.

Two evaluations run at the same trial seed meet the same trials (hallway, density, episode and crowd draws;
``train/eval.py --seed``), so their success flags pair up trial by trial. Pairing removes the draw-to-draw
spread that makes two unpaired tables 10-15 points apart at the 40-trial =1.0 bin (train/RESULTS.md): only
the trials where the two methods disagree carry information. For each bin this reports

- the success rates and their difference A - B, pooled over every paired trial (all seeds given);
- a 95 % paired-bootstrap interval of the difference (trials resampled in pairs, within the bin);
- the exact McNemar test: under "A and B succeed equally often", the trials won by A alone among the
  discordant ones are Binomial(n_discordant, 1/2); the two-sided p-value is exact (no chi-square
  approximation: the discordant counts of one comparison are tens to hundreds; pooled ones pass a thousand).

Across training runs (benchmarks/pool_pairs.py) the pairs, not the trials, are the unit: ``sign_flip_p`` is the
exact sign-flip test of the mean per-pair difference.

Hand-written (a binomial tail, a bootstrap over a few hundred pairs, and 2^k sign patterns) rather than pulling in
scipy for three functions; tests/test_stats.py checks them against values computed by hand.
"""

from __future__ import annotations

import math

import numpy as np

BINS = ("<1.0", "=1.0", ">1.0")
# fields that must agree for two trial records to be the same trial (the protocol, not the method's outcome)
_SAME_TRIAL = ("density", "bin", "layout", "episode", "rng_key")


def mcnemar_exact_p(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value: P(a split at least as uneven as a_only : b_only | fair coin)."""
    if a_only < 0 or b_only < 0:
        raise ValueError(f"discordant counts must be >= 0, got a_only={a_only}, b_only={b_only}")
    n = a_only + b_only
    if n == 0:
        return 1.0
    k = min(a_only, b_only)
    # integer numerator over integer 2^n: Python divides big integers exactly rounded, where the float 2.0 ** n
    # overflows past n = 1023 discordant trials (pooled comparisons reach that)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    return min(1.0, 2.0 * tail)


def sign_flip_p(diffs: list[float]) -> float:
    """Two-sided exact sign-flip (randomization) p of a mean difference over independent pairs: under "the change
    does nothing", each pair's difference is as likely negative as positive, so all 2^k sign patterns are equally
    likely; p is the share whose |mean| is at least the observed one. With k pairs it cannot go below 2 / 2^k
    (0.125 for four pairs). Exact enumeration, as scipy.stats.permutation_test would do for k this small; scipy is
    not a dependency for one loop of at most 2^16 patterns."""
    k = len(diffs)
    if not 1 <= k <= 16:
        raise ValueError(f"sign_flip_p takes 1 to 16 pair differences, got {k}")
    observed = abs(sum(diffs)) - 1e-12 * max(1.0, sum(abs(d) for d in diffs))   # ties count as at least as far
    hits = sum(abs(sum(d if (mask >> i) & 1 else -d for i, d in enumerate(diffs))) >= observed
               for mask in range(2 ** k))
    return hits / 2 ** k


def pair_trials(trials_a: list[dict], trials_b: list[dict]) -> list[tuple[dict, dict]]:
    """Match two lists of per-trial records on (seed, trial); every trial of A must be in B, the same trial."""
    by_key = {(t["seed"], t["trial"]): t for t in trials_b}
    pairs = []
    for ta in trials_a:
        key = (ta["seed"], ta["trial"])
        if key not in by_key:
            raise ValueError(f"trial {ta['trial']} at seed {ta['seed']} of A has no partner in B: "
                             "evaluate both with the same --trials and --seed")
        tb = by_key[key]
        differ = [f for f in _SAME_TRIAL if f in ta and f in tb and ta[f] != tb[f]]
        if differ:
            raise ValueError(f"trial {ta['trial']} at seed {ta['seed']} differs between A and B in {differ}: "
                             "not the same protocol (hallways, densities or trial grid)")
        pairs.append((ta, tb))
    return pairs


def paired_bootstrap_ci(a: np.ndarray, b: np.ndarray, n_boot: int = 10000, seed: int = 0,
                        level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of mean(a) - mean(b) with the pairs resampled together."""
    if len(a) != len(b) or len(a) == 0:
        raise ValueError(f"need two equal, non-empty samples, got {len(a)} and {len(b)}")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(a), size=(n_boot, len(a)))
    d = a[idx].mean(1) - b[idx].mean(1)
    lo, hi = np.quantile(d, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def compare(trials_a: list[dict], trials_b: list[dict], key: str = "success", n_boot: int = 10000) -> dict:
    """Per-bin paired comparison of a boolean per-trial outcome (``success`` by default) of A against B."""
    pairs = pair_trials(trials_a, trials_b)
    out = {}
    for b in BINS:
        sel = [(ta, tb) for ta, tb in pairs if ta["bin"] == b]
        if not sel:
            continue
        xa = np.array([bool(ta[key]) for ta, _ in sel], dtype=float)
        xb = np.array([bool(tb[key]) for _, tb in sel], dtype=float)
        a_only, b_only = int(((xa == 1) & (xb == 0)).sum()), int(((xa == 0) & (xb == 1)).sum())
        lo, hi = paired_bootstrap_ci(xa, xb, n_boot=n_boot)
        out[b] = {"n": len(sel), "seeds": sorted({ta["seed"] for ta, _ in sel}),
                  "a": float(xa.mean()), "b": float(xb.mean()), "diff": float(xa.mean() - xb.mean()),
                  "ci95": [lo, hi], "a_only": a_only, "b_only": b_only,
                  "mcnemar_p": mcnemar_exact_p(a_only, b_only)}
    return out
