"""Markdown tables of evaluation results from eval JSONs (train/eval.py --out).

    python benchmarks/results_table.py benchmarks/results/eval/*.json
    python benchmarks/results_table.py --pool benchmarks/results/eval/h100_reward/yield/*_seed?.json
    python benchmarks/results_table.py --violations benchmarks/results/eval/h100_evasion/yield/*_seed?.json

Without --pool: one row per file, the paper's Table 1 columns (success, time to completion, goal rate per bin).

With --pool: one row per method, its trial seeds pooled, the columns of train/RESULTS.md's study tables: success and
goal rate per bin, mean time to goal per bin, the timeout rate below 1.0 p/m^2, violations started by the robot /
by a person (and how many hit an inattentive walker), the median offset to the traffic side, and the median command
toward a person after the last sighting. A method is the file's name without its ``_seed<N>`` part, in its folder
(benchmarks/gpu_eval_seeds.sh writes NAME_seedN.json); files pooled together must hold one policy at distinct trial
seeds, told apart as benchmarks/compare.py does (the checkpoint's digest, whatever the file was called, else the
baseline and its parameters).

With --violations (the same pooling): who walks into whom, the columns of train/RESULTS.md's readouts of the
violations. Robot- and person-initiated violations by where on the robot they landed (front / side / rear), how many
of the person-initiated ones hit a part seen within 1 s before, the median robot speed and walker closing speed at
them, and the time someone is on a collision course with the robot (mean per trial, and over the trials with people
the summed time on a course over their summed episode time).
"""
import argparse
import os
import pathlib
import re
import statistics
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from compare import load_eval, policy_key  # noqa: E402  (one definition of "the same policy" and of an eval file)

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


def _median(xs):
    """The median of the values that are not None, or None if there is none."""
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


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
    out["offset_to_traffic_side_median_m"] = _median([x.get("offset_to_traffic_side_m") for x in trials])
    out["cmd_toward_after_seen_median_mps"] = _median([x.get("cmd_toward_after_seen_mps") for x in trials])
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


SECTORS = ("front", "side", "rear")
SEEN_WITHIN_S = 1.0


def violation_readout(trials: list[dict]) -> dict:
    """The --violations columns over one method's trials (all seeds together)."""
    viol = [x for x in trials if x["violation"]]
    by = {who: [x for x in viol if x["violation_initiator"] == who] for who in ("robot", "person")}
    person = by["person"]
    crowded = [x for x in trials if x["density"] > 0]
    crowded_time_s = sum(x["episode_time_s"] for x in crowded)
    has_course = all("collision_course_time_s" in x for x in trials)   # files older than the metric lack it
    return {
        "sectors": {who: {k: sum(x["violation_sector"] == k for x in v) for k in SECTORS} for who, v in by.items()},
        "person_seen_within_1s": sum(x["hit_part_last_seen_s"] is not None
                                     and x["hit_part_last_seen_s"] <= SEEN_WITHIN_S for x in person),
        "person_robot_speed_median_mps": _median([x["robot_speed_at_violation_mps"] for x in person]),
        "person_closing_speed_median_mps": _median([x["person_approach_mps"] for x in person]),
        "collision_course_mean_s": (statistics.mean(x["collision_course_time_s"] for x in trials)
                                    if has_course else None),
        "collision_course_share_crowded": (sum(x["collision_course_time_s"] for x in crowded) / crowded_time_s
                                           if has_course and crowded_time_s > 0 else None),
    }


def violations_row(label: str, seeds: list[int], v: dict) -> str:
    def sectors(who):
        c = v["sectors"][who]
        return f"{sum(c.values())} ({' / '.join(str(c[k]) for k in SECTORS)})"
    def speed(x):
        return "–" if x is None else f"{x:.2f}"
    course, share = v["collision_course_mean_s"], v["collision_course_share_crowded"]
    course = "–" if course is None else f"{course:.2f} s ({'–' if share is None else f'{100 * share:.0f} %'})"
    return (f"| {label} (seeds {','.join(map(str, seeds))}) | {sectors('robot')} | {sectors('person')} "
            f"| {v['person_seen_within_1s']} | {speed(v['person_robot_speed_median_mps'])} / "
            f"{speed(v['person_closing_speed_median_mps'])} m/s | {course} |")


def main_pool(paths, violations: bool = False):
    loaded = {path: load_eval(path) for path in paths}     # every file checked before any row is printed
    groups: dict[str, list] = {}
    for path in paths:
        groups.setdefault(pool_key(path), []).append(path)
    if violations:
        print("| method | robot-initiated (front / side / rear) | person-initiated (front / side / rear) "
              "| person-initiated, the hit part seen within 1 s | robot speed / walker closing speed at them "
              "(median) | on a collision course per trial (share of the summed time of the trials with people) |")
        print("| --- | --- | --- | --- | --- | --- |")
    else:
        print("| method | success <1 / =1 / >1 p/m^2 | goal reached | time to goal [s] | timeouts <1.0 "
              "| violations robot / person (on inattentive walkers) | median offset to the traffic side "
              "| command toward the person after the last sighting (median) |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for key, files in groups.items():
        trials, seeds, policies = [], [], set()
        for path in files:
            d = loaded[path]
            m = d["meta"]
            seeds.append(m.get("seed"))
            policies.add(policy_key(m, path))
            trials += d["trials"]
        if len(policies) != 1:
            raise SystemExit(f"{key}: the files {files} hold different policies {sorted(policies)}")
        if len(set(seeds)) != len(seeds):
            raise SystemExit(f"{key}: trial seed repeated in {files} (seeds {seeds}): one file per trial seed")
        if violations:
            print(violations_row(key, sorted(seeds), violation_readout(trials)))
        else:
            print(pooled_row(key, sorted(seeds), pooled(trials)))


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+", help="eval JSONs written by train/eval.py --out")
    ap.add_argument("--pool", action="store_true", help="one row per method, its trial seeds pooled")
    ap.add_argument("--violations", action="store_true",
                    help="with the same pooling: who walks into whom, from where, and the collision-course time")
    args = ap.parse_args(argv)
    if args.pool or args.violations:
        return main_pool(args.files, violations=args.violations)
    print("| method | <1.0 p/m² | =1.0 p/m² | >1.0 p/m² |")
    print("| --- | --- | --- | --- |")
    print("| paper (360 trials, IsaacGym) | 96 % / 11.28 (2.32) / – | 90 % / 13.25 (5.37) / – | 73 % / 16.32 (6.94) / – |")
    for p in args.files:
        d = load_eval(p)
        m = d["meta"]
        label = f"{m.get('method', p)} ({m.get('num_trials', len(d['trials']))} trials, {m.get('device', '')})"
        print(row(label, d["summary"]["bins"]))


if __name__ == "__main__":
    main(sys.argv[1:])
