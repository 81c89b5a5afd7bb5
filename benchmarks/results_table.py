"""Markdown tables of evaluation results from eval JSONs (train/eval.py --out).

    python benchmarks/results_table.py benchmarks/results/eval/*.json
    python benchmarks/results_table.py --pool benchmarks/results/eval/h100_reward/yield/*_seed?.json

Without --pool: one row per file, the paper's Table 1 columns (success, time to completion, goal rate per bin).

With --pool: one row per method, its trial seeds pooled, the columns of train/RESULTS.md's study tables: success and
goal rate per bin, mean time to goal per bin, the timeout rate below 1.0 p/m^2, violations started by the robot /
by a person (and how many hit an inattentive walker), the median offset to the traffic side, and the median command
toward a person after the last sighting. A method is the file's name without its ``_seed<N>`` part, in its folder
(benchmarks/gpu_eval_seeds.sh writes NAME_seedN.json); files pooled together must hold one policy (the same
checkpoint_sha256 and method) at distinct trial seeds.
"""
import argparse
import json
import os
import re
import statistics
import sys

BINS = ("<1.0", "=1.0", ">1.0")


def row(label, bins):
    cells = []
    for b in BINS:
        s = bins[b]
        t = "–" if s.get("time_mean_s") is None else f"{s['time_mean_s']:.2f} ({s['time_std_s']:.2f})" \
            if s.get("time_std_s") is not None else f"{s['time_mean_s']:.2f}"
        cells.append(f"{100 * s['success']:.0f} % / {t} / {100 * s['goal_rate']:.0f} %")
    return f"| {label} | " + " | ".join(cells) + " |"


def pool_key(path: str) -> str:
    """The method a file belongs to: its folder and name without ``_seed<N>`` and the extension."""
    stem = re.sub(r"_seed\d+$", "", os.path.splitext(os.path.basename(path))[0])
    return os.path.join(os.path.basename(os.path.dirname(os.path.abspath(path))), stem)


def pooled(trials: list[dict]) -> dict:
    """The RESULTS study columns over one method's trials (all seeds together)."""
    out = {"n": len(trials), "bins": {}}
    for b in BINS:
        t = [x for x in trials if x["bin"] == b]
        if not t:
            raise SystemExit(f"no trials in bin {b}: pool whole 360-trial evaluations")
        times = [x["time_to_goal_s"] for x in t if x["reached_goal"]]
        out["bins"][b] = {"n": len(t), "success": sum(bool(x["success"]) for x in t) / len(t),
                          "goal_rate": sum(bool(x["reached_goal"]) for x in t) / len(t),
                          "time_mean_s": statistics.mean(times) if times else None,
                          "timeout_rate": sum(bool(x["timeout"]) for x in t) / len(t)}
    violations = [x for x in trials if x["violation"]]
    out["violations_robot"] = sum(x["violation_initiator"] == "robot" for x in violations)
    out["violations_person"] = sum(x["violation_initiator"] == "person" for x in violations)
    out["violations_inattentive"] = sum(x["hit_person"] == "inattentive" for x in violations)
    offsets = [x["offset_to_traffic_side_m"] for x in trials if x.get("offset_to_traffic_side_m") is not None]
    out["offset_to_traffic_side_median_m"] = statistics.median(offsets) if offsets else None
    cmds = [x["cmd_toward_after_seen_mps"] for x in trials if x.get("cmd_toward_after_seen_mps") is not None]
    out["cmd_toward_after_seen_median_mps"] = statistics.median(cmds) if cmds else None
    return out


def pooled_row(label: str, seeds: list[int], p: dict) -> str:
    def per_bin(key, fmt):
        return " / ".join("–" if p["bins"][b][key] is None else fmt(p["bins"][b][key]) for b in BINS)
    off, cmd = p["offset_to_traffic_side_median_m"], p["cmd_toward_after_seen_median_mps"]
    return (f"| {label} (seeds {','.join(map(str, seeds))}; {p['n']} trials) "
            f"| {per_bin('success', lambda v: f'{100 * v:.1f}')} % "
            f"| {per_bin('goal_rate', lambda v: f'{100 * v:.1f}')} % "
            f"| {per_bin('time_mean_s', lambda v: f'{v:.2f}')} "
            f"| {100 * p['bins']['<1.0']['timeout_rate']:.1f} % "
            f"| {p['violations_robot']} / {p['violations_person']} ({p['violations_inattentive']}) "
            f"| {'–' if off is None else f'{off:+.2f} m'} | {'–' if cmd is None else f'{cmd:.2f} m/s'} |")


def main_pool(paths):
    groups: dict[str, list] = {}
    for path in paths:
        groups.setdefault(pool_key(path), []).append(path)
    print("| method | success <1 / =1 / >1 p/m^2 | goal reached | time to goal [s] | timeouts <1.0 "
          "| violations robot / person (on inattentive walkers) | median offset to the traffic side "
          "| command toward the person after the last sighting (median) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for key, files in groups.items():
        trials, seeds, policies = [], [], set()
        for path in files:
            d = json.load(open(path))
            m = d["meta"]
            seeds.append(m.get("seed"))
            policies.add((m.get("method"), m.get("checkpoint_sha256")))
            trials += d["trials"]
        if len(policies) != 1:
            raise SystemExit(f"{key}: the files {files} hold different policies {sorted(map(str, policies))}")
        if len(set(seeds)) != len(seeds):
            raise SystemExit(f"{key}: trial seed repeated in {files} (seeds {seeds}): one file per trial seed")
        print(pooled_row(key, sorted(seeds), pooled(trials)))


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+", help="eval JSONs written by train/eval.py --out")
    ap.add_argument("--pool", action="store_true", help="one row per method, its trial seeds pooled")
    args = ap.parse_args(argv)
    if args.pool:
        return main_pool(args.files)
    print("| method | <1.0 p/m² | =1.0 p/m² | >1.0 p/m² |")
    print("| --- | --- | --- | --- |")
    print("| paper (360 trials, IsaacGym) | 96 % / 11.28 (2.32) / – | 90 % / 13.25 (5.37) / – | 73 % / 16.32 (6.94) / – |")
    for p in args.files:
        d = json.load(open(p))
        m = d["meta"]
        label = f"{m.get('method', p)} ({m.get('num_trials', len(d['trials']))} trials, {m.get('device', '')})"
        print(row(label, d["summary"]["bins"]))


if __name__ == "__main__":
    main(sys.argv[1:])
