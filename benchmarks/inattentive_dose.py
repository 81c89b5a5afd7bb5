"""Success against how many people in a trial ignore the robot, at a fixed density.

    python benchmarks/inattentive_dose.py benchmarks/results/eval/h100_queue_attention_next/yield/h200_5m_look_tied_seed?.json \
        --out /tmp/dose.json

At one of the protocol's density levels a trial's head count is nearly fixed (the hallways' areas differ a little),
and each person is an inattentive walker by an independent draw (``crowd.inattentive_fraction`` 0.2, among the
80 % who do not stand; kernels/resets.py). So the number of them varies from trial to trial by chance alone, and
its association with the outcome at a fixed density is theirs, not the density's. Per level: the trials, the
median count, and success at or below it and above it; over the levels where the count varies the same, summed,
with a stratified permutation p of the score statistic sum over trials of (count - its level's mean) x success,
the success flags shuffled within each level (two-sided, 10,000 draws, seeded), and the within-level
least-squares slope of success on the count (score / sum of squared centred counts): what one more such person
in the trial costs at a fixed density. ``--field num_standing`` reads people standing
instead (standing people keep their place and are in view: a control), ``num_pedestrians`` the head count itself.

``--vs FILES`` compares two methods on the same trials (the same trial seeds): the difference of their slopes,
sum over trials of (count - its level's mean) x (success A - success B) over the summed squared centred counts,
with a paired permutation p (each trial's two outcomes swapped or not, at random): does one method pay less per
such person than the other, beyond what the shared trials give both.

Files made before the records kept the counts (2026-12-25) are recounted: a trial's crowd is drawn by the reset
alone, from the trial seed and the trial's ``rng_key`` (kernels/resets.py ``world_rng_key``), so a CPU env built
from the file's config and reset to the file's trials draws the same crowd. The recount is checked against each
record's ``num_pedestrians`` and ``traffic_side`` and refused where one differs.

The permutations are drawn with numpy rather than scipy.stats.permutation_test: scipy is not a dependency, and a
stratified shuffle of 0/1 flags is a few lines.
"""
from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import shlex
import statistics
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from compare import load_eval, policy_key  # noqa: E402  (one definition of an eval file and of "the same policy")
from warpcrowd.stats import pair_trials  # noqa: E402  (one definition of "the same trial")

FIELDS = ("num_inattentive", "num_standing", "num_pedestrians")
RECOUNT_WORLDS = 45


def recount(meta: dict, trials: list[dict], num_envs: int = RECOUNT_WORLDS) -> list[dict]:
    """Each trial's crowd classes, drawn again by resetting a CPU env built from the file's config to its trials."""
    from warpcrowd.config import WarpCrowdConfig
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig.from_dict(meta["config"])
    cfg.device, cfg.num_envs = "cpu", num_envs
    cfg.validate()
    env = WarpCrowdEnv(cfg, render_depth=False)
    out = []
    for start in range(0, len(trials), num_envs):
        wave = trials[start:start + num_envs]
        full = wave + [wave[-1]] * (num_envs - len(wave))
        env.reset_trials(np.array([t["layout"] for t in full], np.int32),
                         np.array([t["episode"] for t in full], np.int32),
                         np.array([t["rng_key"] for t in full], np.int32),
                         np.array([t["density"] for t in full], np.float32))
        counts = {k: v.cpu().numpy() for k, v in env.crowd_class_counts().items()}
        side = env.world.world_lane_side.numpy()
        for j, t in enumerate(wave):
            drawn = ("right" if side[j] > 0 else "left", int(counts["num_people"][j]))
            if drawn != (t.get("traffic_side", drawn[0]), t["num_pedestrians"]):
                raise SystemExit(f"error: trial {t['trial']} (seed {t['seed']}): the recount draws {drawn[1]} people "
                                 f"in {drawn[0]}-hand traffic, the record {t['num_pedestrians']} in "
                                 f"{t.get('traffic_side')}: not the same crowd, so no count is given")
            out.append({**t, "num_standing": int(counts["num_standing"][j]),
                        "num_inattentive": int(counts["num_inattentive"][j])})
    return out


def dose(trials: list[dict], field: str = "num_inattentive", permutations: int = 10000, seed: int = 0) -> dict:
    """The per-level median split and the stratified permutation test (module docstring)."""
    levels: dict[float, list[dict]] = {}
    for t in trials:
        levels.setdefault(float(t["density"]), []).append(t)
    rows, centred, success, strata = [], [], [], []
    for d in sorted(levels):
        ts = levels[d]
        c = np.array([t[field] for t in ts], float)
        s = np.array([bool(t["success"]) for t in ts], float)
        med = float(statistics.median(c))
        low, high = c <= med, c > med
        rows.append({"density": d, "n": len(ts), "count_mean": float(c.mean()), "count_median": med,
                     "varies": bool(c.max() > c.min()),
                     "n_low": int(low.sum()), "success_low": int(s[low].sum()),
                     "n_high": int(high.sum()), "success_high": int(s[high].sum())})
        centred.append(c - c.mean())
        success.append(s)
        strata.append(len(ts))
    score = float(sum((c * s).sum() for c, s in zip(centred, success)))
    # the within-level least-squares slope of success on the count: what one more such person costs at a fixed density
    spread = float(sum((c * c).sum() for c in centred))
    slope = score / spread if spread > 0 else None
    rng = np.random.default_rng(seed)
    as_far = 0
    for _ in range(permutations):
        perm = sum((c * rng.permutation(s)).sum() for c, s in zip(centred, success))
        as_far += abs(perm) >= abs(score) - 1e-9
    # levels where the count does not vary (the empty hallway) tell nothing and add nothing to the score
    tot = {k: sum(r[k] for r in rows if r["varies"]) for k in ("n_low", "success_low", "n_high", "success_high")}
    return {"field": field, "levels": rows, "pooled": tot, "score": score, "slope_per_person": slope,
            "p_permutation": (as_far + 1) / (permutations + 1), "permutations": permutations}


def slope_difference(trials_a: list[dict], trials_b: list[dict], field: str = "num_inattentive",
                     permutations: int = 10000, seed: int = 0) -> dict:
    """A's within-level slope minus B's on the same trials, and its paired permutation p (module docstring)."""
    pairs = pair_trials(trials_a, trials_b)
    levels: dict[float, list] = {}
    for a, b in pairs:
        if a[field] != b[field]:
            raise SystemExit(f"error: trial {a['trial']} (seed {a['seed']}) has {field} {a[field]} in A and "
                             f"{b[field]} in B: not the same crowd")
        levels.setdefault(float(a["density"]), []).append((a[field], float(bool(a["success"])) - float(bool(b["success"]))))
    centred, delta = [], []
    for rows in levels.values():
        c = np.array([r[0] for r in rows], float)
        centred.append(c - c.mean())
        delta.append(np.array([r[1] for r in rows]))
    c, d = np.concatenate(centred), np.concatenate(delta)
    spread = float((c * c).sum())
    if spread == 0:
        raise SystemExit(f"error: {field} does not vary within any density level: no slope to compare")
    stat = float((c * d).sum())
    rng = np.random.default_rng(seed)
    flips = rng.choice((-1.0, 1.0), size=(permutations, len(d)))
    as_far = int((np.abs(flips @ (c * d)) >= abs(stat) - 1e-9).sum())
    return {"field": field, "trials": len(pairs), "slope_difference": stat / spread,
            "p_permutation": (as_far + 1) / (permutations + 1), "permutations": permutations}


def _rate(k: int, n: int) -> str:
    return f"{k}/{n} ({100 * k / n:.0f} %)" if n else "–"


def load_side(paths: list[str], field: str):
    """One method's files: their trials (recounted where the records lack ``field``), seeds and sources."""
    trials, policies, seeds, recounted, sources = [], set(), [], [], []
    for path in paths:
        d = load_eval(path)
        m = d["meta"]
        policies.add(policy_key(m, path))
        seeds.append(m.get("seed"))
        ts = d["trials"]
        if field != "num_pedestrians" and any(field not in t for t in ts):
            ts = recount(m, ts)
            recounted.append(path)
        trials += ts
        sources.append({"file": path, **{k: m.get(k) for k in ("method", "seed", "card", "device", "date")}})
    if len(policies) != 1:
        raise SystemExit(f"error: the files {paths} hold different policies {sorted(policies)}: one policy a side")
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"error: trial seed repeated (seeds {seeds}): one file per trial seed")
    return trials, seeds, recounted, sources


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+", help="eval JSONs of one policy (train/eval.py --out), distinct trial seeds")
    ap.add_argument("--field", default="num_inattentive", choices=FIELDS, help="the per-trial count to read")
    ap.add_argument("--permutations", type=int, default=10000, help="permutation draws (>= 100)")
    ap.add_argument("--vs", nargs="+", metavar="FILE", help="another method's eval JSONs at the same trial seeds: "
                    "the difference of the slopes, paired permutation p")
    ap.add_argument("--out", help="write the numbers as JSON here")
    args = ap.parse_args(argv)
    if args.permutations < 100:
        raise SystemExit(f"error: --permutations must be >= 100, got {args.permutations}")
    trials, seeds, recounted, sources = load_side(args.files, args.field)
    res = dose(trials, args.field, args.permutations)
    print(f"{sources[0]['method']}, trial seeds {sorted(seeds)}: success by {args.field} at each density level "
          f"(median split){'; recounted: ' + ', '.join(recounted) if recounted else ''}\n")
    print(f"| density [p/m^2] | trials | {args.field}: mean (median) | success at or below the median | above it |")
    print("| --- | --- | --- | --- | --- |")
    for r in res["levels"]:
        print(f"| {r['density']:.1f} | {r['n']} | {r['count_mean']:.1f} ({r['count_median']:g}) "
              f"| {_rate(r['success_low'], r['n_low'])} | {_rate(r['success_high'], r['n_high'])} |")
    p = res["pooled"]
    print(f"| the levels where it varies | {p['n_low'] + p['n_high']} | | {_rate(p['success_low'], p['n_low'])} "
          f"| {_rate(p['success_high'], p['n_high'])} |")
    slope = "–" if res["slope_per_person"] is None else f"{100 * res['slope_per_person']:+.1f} points"
    print(f"\nsuccess per person more at a fixed density (within-level slope): {slope}; stratified permutation p "
          f"(score {res['score']:+.1f}, {res['permutations']} draws): {res['p_permutation']:.4g}")
    if args.vs:
        trials_b, _, recounted_b, sources_b = load_side(args.vs, args.field)
        recounted += recounted_b
        res_b = dose(trials_b, args.field, args.permutations)
        res["vs"] = {"sources": sources_b, "slope_per_person": res_b["slope_per_person"],
                     **slope_difference(trials, trials_b, args.field, args.permutations)}
        v = res["vs"]
        print(f"against {sources_b[0]['method']} ({v['trials']} paired trials): its slope "
              f"{100 * res_b['slope_per_person']:+.1f} points; A - B {100 * v['slope_difference']:+.1f} points per "
              f"person, paired permutation p {v['p_permutation']:.4g}")
    if args.out:
        meta = {"command": "python benchmarks/inattentive_dose.py " + shlex.join(sys.argv[1:] if argv is None else argv),
                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "sources": sources, "recounted": recounted}
        with open(args.out, "w") as f:
            json.dump({"meta": meta, **res}, f, indent=1)
    return res


if __name__ == "__main__":
    main()
