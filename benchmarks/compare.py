"""Paired comparison of two methods' 360-trial evaluations, bin by bin (warpcrowd/stats.py).

    python benchmarks/compare.py --a benchmarks/results/eval/policy_h200_5m_{cpu360,seed1_cpu360}.json \
        --b benchmarks/results/eval/baseline_social_force_{cpu360,seed1_cpu360}.json

Each file is one evaluation at one trial seed; A's and B's files are paired trial by trial on (seed, trial),
so give both methods the same seeds. A side's files must hold one policy: the same checkpoint digest
(checkpoint_sha256, whatever the file was called), or the same baseline. Each side is named by its method and, for a
checkpoint, the first 8 hex digits of its digest. Prints a markdown table; --out writes the numbers as JSON.

Where the two sides ran in other conditions (the crowd, the robot, the physics: a comparison of the same weights on
two drives is one), it says so and --out records them: the difference is then the condition's as well as the
method's. --only FIELD=VALUE keeps the trials whose records have that value on both sides, e.g. --only
traffic_side=right for the right-hand trials of a mixed-traffic evaluation (the side is drawn from a stream of its
own, so those trials are the right-hand evaluation's same trials, and the two crowds' traffic_side settings are then
no difference of conditions).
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
from warpcrowd.trained import CROWD_SECTIONS, DYNAMICS_SECTIONS, PROTOCOL_KEYS  # noqa: E402


def load_eval(path: str) -> dict:
    """One ``train/eval.py --out`` file, refused by name when it is not one (a ``compare.py`` report or a curves
    file passed by a glob such as ``yield/*.json``, a truncated write, another tool's JSON)."""
    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"error: {path}: not a readable eval JSON ({e})")
    if not isinstance(d, dict) or not isinstance(d.get("meta"), dict) or not isinstance(d.get("trials"), list):
        what = ("a compare.py report" if isinstance(d, dict) and "bins" in d and "a" in d
                else "a curves file" if isinstance(d, dict) and "runs" in d else "not written by train/eval.py --out")
        raise SystemExit(f"error: {path}: {what}; expected an eval JSON with 'meta' and 'trials' "
                         "(train/eval.py --out)")
    return d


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


def conditions_of(meta: dict) -> dict:
    """What a file's trials ran in besides the trials themselves: the crowd (not its density, which the trial sets)
    and the dynamics sections: what train/eval.py says differs from training (warpcrowd.trained.run_config)."""
    cfg = meta.get("config") or {}
    return {f"{sec}.{k}": v for sec in (*CROWD_SECTIONS, *DYNAMICS_SECTIONS) for k, v in (cfg.get(sec) or {}).items()
            if (sec, k) not in PROTOCOL_KEYS}


# A setting that each trial's record resolves: crowd.traffic_side "random" draws a side per trial and the record
# says which ("traffic_side"), so trials kept by --only traffic_side=right ran in a right-hand crowd on both sides.
RESOLVED_PER_TRIAL = {"crowd.traffic_side": "traffic_side"}


def condition_differences(meta_a: dict, meta_b: dict, trials_a: list[dict] = (), trials_b: list[dict] = ()) -> list[str]:
    """The settings both files record and hold different values of (an older file records fewer). A setting in
    RESOLVED_PER_TRIAL is no difference where the compared trials' records hold the same values of it on both
    sides."""
    ca, cb = conditions_of(meta_a), conditions_of(meta_b)
    out = []
    for k in sorted(set(ca) & set(cb)):
        field = RESOLVED_PER_TRIAL.get(k)
        if ca[k] == cb[k] or (field and _same_per_trial(trials_a, trials_b, field)):
            continue
        out.append(f"{k} {ca[k]!r} (A) / {cb[k]!r} (B)")
    return out


def _same_per_trial(trials_a: list[dict], trials_b: list[dict], field: str) -> bool:
    """Both sides' trials record ``field``, and with the same set of values."""
    if not trials_a or not trials_b or not all(field in t for t in (*trials_a, *trials_b)):
        return False
    return {t[field] for t in trials_a} == {t[field] for t in trials_b}


def parse_only(items: list[str]) -> dict:
    """--only FIELD=VALUE pairs; VALUE is read as JSON where it parses (true, 1.0), else as a string."""
    out = {}
    for item in items:
        field, sep, value = item.partition("=")
        if not sep or not field:
            raise SystemExit(f"error: --only {item!r}: expected FIELD=VALUE, e.g. traffic_side=right")
        try:
            out[field] = json.loads(value)
        except json.JSONDecodeError:
            out[field] = value
    return out


def select(trials: list[dict], only: dict, side: str) -> list[dict]:
    """The trials whose records hold every --only value (a field a record lacks is an error naming it)."""
    for field in only:
        if trials and field not in trials[0]:
            raise SystemExit(f"error: --only {field}: side {side}'s trial records have no field {field!r}")
    return [t for t in trials if all(t.get(f) == v for f, v in only.items())]


def load(paths, metas_out: list | None = None):
    """One side's trials over its trial-seed files; the files must hold one policy. ``metas_out`` collects
    (file, meta) pairs for ``check_same_protocol``."""
    trials, names, keys, sources = [], set(), set(), []
    for p in paths:
        d = load_eval(p)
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
    ap.add_argument("--only", action="append", default=[], metavar="FIELD=VALUE",
                    help="keep only the trials whose records have this value, on both sides (repeatable)")
    ap.add_argument("--out", help="write the comparison as JSON here")
    args = ap.parse_args(argv)
    only = parse_only(args.only)
    metas = []
    ta, na, sa = load(args.a, metas)
    nfiles_a = len(metas)
    tb, nb, sb = load(args.b, metas)
    check_same_protocol(metas)
    ta, tb = select(ta, only, "A"), select(tb, only, "B")
    for side, kept in (("A", ta), ("B", tb)):
        if not kept:
            raise SystemExit(f"error: no trial of {side} has {only}")
    differ = condition_differences(metas[0][1], metas[nfiles_a][1], ta, tb)   # of the trials kept
    if differ:
        print("note: A and B ran in other conditions, so the difference is theirs as well as the methods': "
              + "; ".join(differ), file=sys.stderr)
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
                "a": sa, "b": sb,    # each input's card, date and command: where the compared numbers were made
                "only": only, "conditions_differ": differ}
        json.dump({"meta": meta, "a": args.a, "b": args.b, "key": args.key, "bins": res}, open(args.out, "w"), indent=1)
    return res


if __name__ == "__main__":
    main()
