"""How much of a trial's outcome is the trial: success of several controllers on the same 360 trials, overlaid.

    python benchmarks/outcome_overlap.py benchmarks/results/eval/{policy_h200_5m,baseline_social_force}_cpu360.json \
        --out overlap.json

Every file is one evaluation at the same trial seed and ``--num_envs`` (checked: on the CPU a trial is the same
trial only then, README "What is deterministic"). Per bin it prints each controller's success, the best one,
the share of trials that *some* controller succeeds in (the union), the share that every one fails, and, for the
spread of the failures, the variance of the number of controllers failing a trial against what independent
failures with the same rates would give (equal: outcomes are luck of the crowd; much larger: some trials are
hard for everyone). Pairs: A, B, A or B, A and B.
"""
from __future__ import annotations

import argparse
import datetime
import itertools
import json
import os
import pathlib
import shlex
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from compare import load_eval  # noqa: E402  (one definition of an eval file for every tool)

BINS = ("<1.0", "=1.0", ">1.0")


def load(paths):
    names, rows, bins, key, sources = [], [], None, None, []
    for p in paths:
        d = load_eval(p)
        m = d["meta"]
        sources.append({"file": p, **{k: m.get(k) for k in ("method", "seed", "num_envs", "device", "card", "date",
                                                             "command")}})
        k = (m.get("seed"), m.get("num_envs"), m.get("num_trials"), m.get("device"))
        if key is not None and k != key:
            raise SystemExit(f"{p}: seed / num_envs / trials / device {k} differ from the first file's {key}")
        key = k
        trials = sorted(d["trials"], key=lambda t: t["trial"])
        b = np.array([t["bin"] for t in trials])
        if bins is not None and not np.array_equal(b, bins):
            raise SystemExit(f"{p}: not the same trials as the first file")
        bins = b
        rows.append([bool(t["success"]) for t in trials])
        names.append(os.path.basename(p).removesuffix(".json"))
    return names, np.array(rows, dtype=bool), bins, sources


def overlap(success: np.ndarray, bins: np.ndarray) -> dict:
    """success (controllers, trials) bool, bins (trials,) -> per-bin numbers (shares in [0, 1])."""
    out = {}
    for b in BINS:
        s = success[:, bins == b]
        if s.shape[1] == 0:
            continue
        fails = (~s).sum(0)
        p = (~s).mean(1)
        out[b] = {
            "trials": int(s.shape[1]),
            "success": s.mean(1).tolist(),
            "best": float(s.mean(1).max()),
            "union": float(s.any(0).mean()),
            "all_fail": float((~s.any(0)).mean()),
            "failing_controllers_var": float(fails.var()),
            "failing_controllers_var_if_independent": float((p * (1 - p)).sum()),
        }
    return out


def pairs(success: np.ndarray, bins: np.ndarray, names) -> list[dict]:
    rows = []
    for i, j in itertools.combinations(range(len(names)), 2):
        for b in BINS:
            m = bins == b
            if not m.any():
                continue
            a, c = success[i, m], success[j, m]
            rows.append({"a": names[i], "b": names[j], "bin": b, "a_success": float(a.mean()),
                         "b_success": float(c.mean()), "a_or_b": float((a | c).mean()),
                         "a_and_b": float((a & c).mean())})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+")
    ap.add_argument("--pairs", nargs="*", default=[], help="names (file stems) whose pairwise overlap to print")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    names, success, bins, sources = load(a.files)
    ov = overlap(success, bins)
    print(f"{len(names)} controllers")
    print("| bin | trials | best | union (some controller succeeds) | every controller fails | var of #failing (independent) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for b, r in ov.items():
        print(f"| {b} | {r['trials']} | {100 * r['best']:.1f} % | {100 * r['union']:.1f} % | {100 * r['all_fail']:.1f} % | "
              f"{r['failing_controllers_var']:.2f} ({r['failing_controllers_var_if_independent']:.2f}) |")
    pr = [r for r in pairs(success, bins, names) if not a.pairs or (r["a"] in a.pairs and r["b"] in a.pairs)]
    if a.pairs:
        print("| A | B | bin | A | B | A or B | A and B |")
        print("| --- | --- | --- | --- | --- | --- | --- |")
        for r in pr:
            print(f"| {r['a']} | {r['b']} | {r['bin']} | {100 * r['a_success']:.1f} | {100 * r['b_success']:.1f} | "
                  f"{100 * r['a_or_b']:.1f} | {100 * r['a_and_b']:.1f} |")
    if a.out:
        meta = {"command": "python benchmarks/outcome_overlap.py " + shlex.join(sys.argv[1:] if argv is None else argv),
                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "sources": sources}   # each input's machine, date and command: where the outcomes were made
        json.dump({"meta": meta, "controllers": names, "bins": ov, "pairs": pr}, open(a.out, "w"), indent=1)


if __name__ == "__main__":
    main()
