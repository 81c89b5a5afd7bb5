"""Paired comparison of two methods' 360-trial evaluations, bin by bin (warpcrowd/stats.py).

    python benchmarks/compare.py --a benchmarks/results/eval/policy_h200_5m_{cpu360,seed1_cpu360}.json \
        --b benchmarks/results/eval/baseline_social_force_{cpu360,seed1_cpu360}.json

Each file is one evaluation at one trial seed; A's and B's files are paired trial by trial on (seed, trial),
so give both methods the same seeds. A side's files must hold one policy: the same checkpoint digest
(checkpoint_sha256, whatever the file was called), or the same baseline. Each side is named by its method and, for a
checkpoint, the first 8 hex digits of its digest. Prints a markdown table; --out writes the numbers as JSON.
"""
import argparse
import datetime
import json
import os
import pathlib
import shlex
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from warpcrowd import stats  # noqa: E402


def policy_key(meta: dict, path: str) -> str:
    """What identifies a file's policy: its checkpoint's sha256 where it has one (the same weights under two file
    names are one policy), else its method (a baseline and its parameters)."""
    sha = meta.get("checkpoint_sha256")
    if isinstance(sha, list):          # an ensemble: its members' digests in order
        sha = "+".join(sha)
    return sha or str(meta.get("method", path))


def protocol_of(meta: dict) -> dict:
    """What makes trial k at seed s the same trial in two files besides the trial grid (which the records carry):
    the hallways (the generator's seed and count, or the stages' file names) and the task's geometry and length.
    The records' layout and episode indices alone do not tell a ``--layout_seed 0`` run from a ``--layout_seed 1``
    one."""
    cfg = meta.get("config") or {}
    scene, task = cfg.get("scene") or {}, cfg.get("task") or {}
    return {"scene.layout_seed": scene.get("layout_seed"), "scene.num_layouts": scene.get("num_layouts"),
            "scene.grid_resolution_m": scene.get("grid_resolution_m"),
            "scene.stages": sorted(os.path.basename(str(s)) for s in scene.get("stage_paths") or []) or None,
            "scene.stage_dir": os.path.basename(str(scene["stage_dir"]).rstrip("/")) if scene.get("stage_dir") else None,
            **{f"task.{k}": task.get(k) for k in ("goal_distance_m", "goal_radius_m", "episode_length_s",
                                                  "episodes_per_layout", "density_levels_ppm2")}}


def check_same_protocol(files_metas: list[tuple[str, dict]]) -> None:
    """Refuse files whose trials are not the same trials (``protocol_of`` differs), naming the field."""
    ref_file, ref = files_metas[0][0], protocol_of(files_metas[0][1])
    for f, m in files_metas[1:]:
        got = protocol_of(m)
        differ = [k for k in ref if ref[k] != got[k]]
        if differ:
            raise SystemExit("error: not the same trials: " + "; ".join(
                f"{k} is {ref[k]!r} in {ref_file} and {got[k]!r} in {f}" for k in differ))


def load(paths, metas_out: list | None = None):
    """One side's trials over its trial-seed files; the files must hold one policy. ``metas_out`` collects
    (file, meta) pairs for ``check_same_protocol``."""
    trials, names, keys, sources = [], set(), set(), []
    for p in paths:
        d = json.load(open(p))
        trials += d["trials"]
        m = d["meta"]
        if metas_out is not None:
            metas_out.append((p, m))
        names.add(str(m.get("method", p)))
        keys.add(policy_key(m, p))
        sources.append({"file": p, **{k: m.get(k) for k in
                                      ("method", "checkpoint_sha256", "seed", "device", "card", "date", "command")}})
    if len(keys) != 1:
        raise SystemExit(f"the files {list(paths)} hold different policies {sorted(keys)}: give each side one policy")
    seeds = [t["seed"] for t in trials]
    if len(set(zip(seeds, (t["trial"] for t in trials)))) != len(trials):
        raise SystemExit(f"the same (seed, trial) appears twice in {list(paths)}: one file per trial seed")
    key = keys.pop()
    # two checkpoints both named model_50.pt are told apart by their sha256's first 8 hex digits
    label = " + ".join(sorted(names)) + (f" (sha256 {key[:8]})" if key not in names else "")
    return trials, label, sources


def _p(p):
    return f"{p:.3f}" if p >= 0.001 else "< 0.001"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", nargs="+", required=True, help="method A's eval JSONs, one per trial seed")
    ap.add_argument("--b", nargs="+", required=True, help="method B's eval JSONs, the same trial seeds")
    ap.add_argument("--key", default="success", choices=["success", "reached_goal", "violation", "contact"],
                    help="the per-trial boolean to compare (default: success)")
    ap.add_argument("--out", help="write the comparison as JSON here")
    args = ap.parse_args(argv)
    metas = []
    ta, na, sa = load(args.a, metas)
    tb, nb, sb = load(args.b, metas)
    check_same_protocol(metas)
    try:
        res = stats.compare(ta, tb, key=args.key)
    except ValueError as e:
        raise SystemExit(f"error: {e}")
    print(f"A = {na}, B = {nb}; {args.key}, paired on (seed, trial)\n")
    print("| bin | trials (seeds) | A | B | A - B [95 % CI] | won by A only / B only | McNemar p |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for b, r in res.items():
        lo, hi = r["ci95"]
        print(f"| {b} | {r['n']} ({','.join(map(str, r['seeds']))}) | {100 * r['a']:.1f} % | {100 * r['b']:.1f} % | "
              f"{100 * r['diff']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] | {r['a_only']} / {r['b_only']} | "
              f"{_p(r['mcnemar_p'])} |")
    if args.out:
        meta = {"command": "python benchmarks/compare.py " + shlex.join(sys.argv[1:] if argv is None else argv),
                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "a": sa, "b": sb}    # each input's card, date and command: where the compared numbers were made
        json.dump({"meta": meta, "a": args.a, "b": args.b, "key": args.key, "bins": res}, open(args.out, "w"), indent=1)
    return res


if __name__ == "__main__":
    main()
