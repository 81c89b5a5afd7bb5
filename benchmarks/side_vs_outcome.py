"""Does the side a policy keeps predict how it does? One row per trained run, and rank correlations across runs.

    python benchmarks/side_vs_outcome.py \
        --run look_tied_s0 benchmarks/results/eval/h100_queue2/look_tied_s0_h100_seed{0,1,2}.json \
        --run lane_tight_s2 benchmarks/results/eval/h200_queue3/lane_tight_s2_h200_seed{0,1,2}.json ... \
        --out benchmarks/results/side_vs_outcome.json

Each ``--run NAME FILE...`` is one controller's evaluations (``train/eval.py --out``), pooled. Per run: the median
over trials with people of ``offset_to_traffic_side_m`` (each trial's median signed offset from the A* path
while moving, positive toward the crowd's side: evaluation.path_offset_m), the same median over the empty hallways
(density 0), success per density bin, and the violations each side started (``violation_initiator``) per 100
trials. Across runs: Spearman's rank correlation of the offset with each outcome and with the empty hallways'
offset (a side kept with nobody there is a habit of the policy, not a reaction to people), and a two-sided
permutation p-value.

Runs on different cards or calls can be compared this way because each row is a whole run's rate, but a
correlation across runs is not a cause: the runs differ in more than their side.

``--curves FILE...`` (training curves, ``benchmarks/tb_curves.py --out``) adds, for each run of the same name
there, the training log's ``Episode/offset_to_traffic_side_m`` at every iteration it kept, and the rank
correlation at each iteration of that early side with the evaluated side and with success below 1.0: how soon a
training run tells whether it will keep to the crowd's side (and so whether a run that will not could be stopped
early).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import shlex
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from compare import load_eval  # noqa: E402  (one definition of an eval file for every tool)

BINS = ("<1.0", "=1.0", ">1.0")
OUTCOMES = ("success_<1.0", "success_=1.0", "success_>1.0", "person_started_per_100", "robot_started_per_100")
SIDE_TAG = "Episode/offset_to_traffic_side_m"     # train/run.py's log of the side kept (warpcrowd/task.py)
EARLY_AGAINST = ("offset_to_traffic_side_median_m", "success_<1.0")


def run_row(paths) -> dict:
    trials, sources = [], []
    for p in paths:
        d = load_eval(p)
        trials += d["trials"]
        m = d["meta"]
        sources.append({"file": p, **{k: m.get(k) for k in ("method", "seed", "card", "date")}})
    with_people = [t["offset_to_traffic_side_m"] for t in trials
                   if t["density"] > 0 and t.get("offset_to_traffic_side_m") is not None]
    if not with_people:
        raise SystemExit(f"{paths[0]}: no trial with people records offset_to_traffic_side_m (an older eval file?)")
    empty = [t["offset_to_traffic_side_m"] for t in trials
             if t["density"] == 0 and t.get("offset_to_traffic_side_m") is not None]
    started = [t["violation_initiator"] for t in trials if t["violation"]]
    row = {"trials": len(trials), "offset_to_traffic_side_median_m": float(np.median(with_people)),
           # the same median over the trials with nobody there: is the side a reaction to people or a habit?
           "offset_to_traffic_side_empty_median_m": float(np.median(empty)) if empty else None,
           "person_started_per_100": 100.0 * started.count("person") / len(trials),
           "robot_started_per_100": 100.0 * started.count("robot") / len(trials), "sources": sources}
    for b in BINS:
        s = [t["success"] for t in trials if t["bin"] == b]
        row[f"success_{b}"] = float(np.mean(s)) if s else None
    return row


def training_sides(curve_files) -> dict[str, dict[int, float]]:
    """{run name: {iteration: the training log's side [m]}} over the runs of these curves files that logged it."""
    out = {}
    for f in curve_files:
        runs = json.load(open(f)).get("runs")
        if not isinstance(runs, dict):
            raise SystemExit(f"{f}: no 'runs' (benchmarks/tb_curves.py --out writes one entry per log dir)")
        for name, run in runs.items():
            points = (run.get("curves") or {}).get(SIDE_TAG)
            if points:
                if name in out:
                    raise SystemExit(f"run {name!r} has the side curve in two curves files; give one")
                out[name] = {int(it): float(v) for it, v in points}
    return out


def early_side_correlations(rows: dict, permutations: int) -> dict:
    """At each training iteration that at least 3 runs logged: Spearman's rho of the training log's side then with
    each of EARLY_AGAINST (the evaluated side, success below 1.0) over those runs."""
    with_log = {n: r for n, r in rows.items() if r.get("training_side_m")}
    iterations = sorted({it for r in with_log.values() for it in r["training_side_m"]})
    out = {}
    for it in iterations:
        have = [r for r in with_log.values() if it in r["training_side_m"]]
        if len(have) < 3:
            continue
        out[it] = {"runs": len(have)}
        for k in EARLY_AGAINST:
            out[it][k] = rank_correlation(have, lambda r: r["training_side_m"][it], lambda r: r[k], permutations)
    return out


def rank_correlation(rows, x, y, permutations: int) -> dict:
    """Spearman's rho of x(row) with y(row) over the rows where both are known, with its permutation p (NaN with
    fewer than 3 such rows)."""
    have = [r for r in rows if x(r) is not None and y(r) is not None]
    rho, p = (spearman([x(r) for r in have], [y(r) for r in have], permutations) if len(have) >= 3
              else (float("nan"), float("nan")))
    return {"spearman_rho": rho, "p_permutation": p, "runs": len(have)}


def ranks(x) -> np.ndarray:
    """Ranks 1..n, ties given their mean rank (as Spearman's rho wants)."""
    x = np.asarray(x, dtype=float)
    order = np.argsort(x, kind="mergesort")
    r = np.empty(len(x))
    r[order] = np.arange(1, len(x) + 1)
    for v in np.unique(x):
        tie = x == v
        r[tie] = r[tie].mean()
    return r


def spearman(x, y, permutations: int = 100_000, seed: int = 0) -> tuple[float, float]:
    """Spearman's rho and a two-sided permutation p-value (y's ranks shuffled; numpy only, since scipy is not a
    dependency of this project)."""
    rx, ry = ranks(x), ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = np.sqrt((rx ** 2).sum() * (ry ** 2).sum())
    if den == 0:
        return float("nan"), float("nan")
    rho = float((rx * ry).sum() / den)
    rng = np.random.default_rng(seed)
    perm = np.array([rng.permutation(ry) for _ in range(permutations)])
    null = perm @ rx / den
    p = float((np.sum(np.abs(null) >= abs(rho) - 1e-12) + 1) / (permutations + 1))
    return rho, p


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", nargs="+", action="append", required=True, metavar=("NAME", "FILE"),
                    help="a run's name and its eval JSON files (repeat for every run)")
    ap.add_argument("--curves", nargs="+", default=[], metavar="FILE",
                    help="training curves JSONs (benchmarks/tb_curves.py): add each run's logged side by name")
    ap.add_argument("--permutations", type=int, default=100_000, help="for the p-values (>= 1000)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.permutations < 1000:
        ap.error(f"--permutations={args.permutations} is out of range; allowed >= 1000")
    if any(len(r) < 2 for r in args.run):
        ap.error("--run takes a name and at least one eval JSON file")
    if len(args.run) < 3:
        ap.error(f"{len(args.run)} runs given; a rank correlation needs at least 3")
    rows = {r[0]: run_row(r[1:]) for r in args.run}
    def side(r):
        return r["offset_to_traffic_side_median_m"]

    # over the runs that have the outcome (a bin can be empty)
    corr = {k: rank_correlation(rows.values(), side, lambda r, k=k: r[k], args.permutations) for k in OUTCOMES}
    empty_corr = rank_correlation(rows.values(), lambda r: r["offset_to_traffic_side_empty_median_m"], side,
                                  args.permutations)
    sides = training_sides(args.curves)
    for name, row in rows.items():
        if name in sides:
            row["training_side_m"] = sides[name]
    early = early_side_correlations(rows, args.permutations) if args.curves else {}

    print(f"| run | offset to the crowd's side [m] | success {' / '.join(BINS)} [%] | violations started by people / "
          "robot per 100 trials |\n| --- | --- | --- | --- |")
    for name, row in sorted(rows.items(), key=lambda kv: kv[1]["offset_to_traffic_side_median_m"]):
        su = " / ".join("-" if row[f"success_{b}"] is None else f"{100 * row[f'success_{b}']:.1f}" for b in BINS)
        print(f"| {name} | {row['offset_to_traffic_side_median_m']:+.2f} | {su} | "
              f"{row['person_started_per_100']:.1f} / {row['robot_started_per_100']:.1f} |")
    print(f"\nSpearman's rho of the offset with, across {len(rows)} runs (two-sided permutation p):")
    for k, c in corr.items():
        print(f"  {k}: {c['spearman_rho']:+.2f} (p = {c['p_permutation']:.3g}; {c['runs']} runs)")
    print(f"  the offset in the empty hallway (density 0): {empty_corr['spearman_rho']:+.2f} "
          f"(p = {empty_corr['p_permutation']:.3g}; {empty_corr['runs']} runs)")
    if args.curves:
        logged = sorted(n for n, r in rows.items() if r.get("training_side_m"))
        print(f"\nThe training log's side at each iteration against the outcome, over the {len(logged)} runs that "
              f"logged it ({', '.join(logged) or 'none'}):\n| iteration | runs | rho with the evaluated side (p) | "
              "rho with success <1.0 (p) |\n| --- | --- | --- | --- |")
        for it, c in early.items():
            print(f"| {it} | {c['runs']} | " + " | ".join(
                f"{c[k]['spearman_rho']:+.2f} ({c[k]['p_permutation']:.3g})" for k in EARLY_AGAINST) + " |")
    report = {"benchmark": "side_vs_outcome",
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "command": shlex.join(["python", "benchmarks/side_vs_outcome.py", *(argv or sys.argv[1:])]),
              # where the evaluations ran (each row's sources name theirs)
              "cards": sorted({str(s.get("card")) for r in rows.values() for s in r["sources"]}),
              "runs": rows, "correlation_with_offset": corr, "empty_hallway_offset_correlation": empty_corr,
              "permutations": args.permutations}
    if args.curves:
        report["training_side_correlation_by_iteration"] = early
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(report, f, indent=1)
            f.write("\n")
        print(f"wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
