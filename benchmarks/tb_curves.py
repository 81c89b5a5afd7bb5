"""Training curves from a run's TensorBoard event files, as the JSON kept in benchmarks/results/.

    python benchmarks/tb_curves.py LOG_DIR [LOG_DIR ...] --every 5 --out curves.json --meta '{"card": ...}'

Reads every ``events.out.tfevents.*`` under each LOG_DIR (all calls of a resumed run share one), keeps the
tags below (the last value logged per iteration wins), one point every ``--every`` iterations plus the last,
and writes ``{**meta, "runs": {name: {"iterations": [first, last], "curves": {tag: [[it, value], ...]}}}}``
where ``name`` is the folder's base name. Uses tensorboard's own event reader (installed with rsl-rl's
logger) rather than parsing the protobufs by hand.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

TAGS = ("Episode/success", "Episode/violation", "Episode/goal_reached", "Episode/peak_force_N",
        "Episode/time_to_goal_s", "Episode/density_ppm2", "Episode/density_effective_ppm2", "Loss/aux",
        "Episode/offset_to_traffic_side_m", "Episode/inattentive_share", "Perf/total_fps", "Train/mean_reward",
        "Constraint/multiplier", "Shield/active", "Loss/learning_rate", "Policy/mean_std", "Loss/imitation",
        "Loss/imitation_weight")


def read_curves(log_dir: str, every: int) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(glob.glob(os.path.join(log_dir, "**", "events.out.tfevents.*"), recursive=True))
    if not files:
        raise SystemExit(f"error: no TensorBoard event files under {log_dir!r}")
    merged: dict[str, dict[int, float]] = {}
    for f in files:
        acc = EventAccumulator(f, size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            if tag in TAGS:
                merged.setdefault(tag, {}).update({e.step: round(float(e.value), 4) for e in acc.Scalars(tag)})
    its = sorted({s for v in merged.values() for s in v})
    keep = {s for s in its if (s - its[0]) % every == 0} | {its[-1]}
    return {"iterations": [its[0], its[-1]],
            "curves": {t: [[s, v[s]] for s in sorted(v) if s in keep] for t, v in merged.items()}}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log_dirs", nargs="+")
    p.add_argument("--every", type=int, default=5, help="keep one point every N iterations (>= 1)")
    p.add_argument("--out", required=True)
    p.add_argument("--meta", type=str, default="{}", help="JSON object merged into the top level (card, command, ...)")
    a = p.parse_args(argv)
    if a.every < 1:
        p.error(f"--every={a.every} is out of range; allowed >= 1")
    out = dict(json.loads(a.meta))
    out["runs"] = {os.path.basename(os.path.normpath(d)): read_curves(d, a.every) for d in a.log_dirs}
    from benchmarks.throughput import write_json   # the benchmarks' one atomic JSON writer

    write_json(a.out, out)
    print(f"wrote {a.out}: " + ", ".join(f"{k} iterations {v['iterations']}" for k, v in out["runs"].items()))


if __name__ == "__main__":
    main()
