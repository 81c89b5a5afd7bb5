"""Evaluate a policy or a baseline with the paper's protocol and print its Table 1.

    python train/eval.py --checkpoint logs/run/model_200.pt            # 360 trials, densities 0.0 .. 1.6
    python train/eval.py --baseline freeze --out results/freeze.json --plots results/freeze_plots
    python train/eval.py --baseline follow --trials 9 --num_envs 9 --device cpu --max_pedestrians 16

Protocol (warpcrowd/evaluation.py, docs/metrics.md): ``--trials`` (default 360) trials on nine density levels
0.0, 0.2, ..., 1.6 persons/m^2 (40 each at 360; any N spreads over the levels), trial k pinned to a hallway,
start/goal and crowd draw from (seed, k); run in waves of ``--num_envs`` worlds; success = 130 N never
exceeded; time to completion over the trials that reached the goal. Evaluation hallways are generated with
``--layout_seed`` (default 1: not the training set, which uses 0), or given with ``--scene``.

Success looks like: a progress bar over trials, then Table 1 (bins <1.0, =1.0, >1.0: success, time to
completion mean (sigma), goal rate, failure causes sensing/mechanical/other) with the paper's numbers
beside; ``--out`` writes per-trial records, per-bin and per-level summaries and the run's metadata as JSON;
``--plots`` writes PNG figures. The same command on ``--device cpu`` writes the same JSON except ``date``.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import shlex
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpcrowd.cli import (MIRROR_NEEDS_CHECKPOINT, StrictParser, add_common_args, add_set_arg,  # noqa: E402
                           check_parent_writable, run_main)
from warpcrowd.baselines import BASELINES, baseline_params  # noqa: E402
from warpcrowd.config import ConfigError  # noqa: E402
from warpcrowd.device import code_digest, code_state  # noqa: E402
from warpcrowd.trained import resolve_checkpoints, run_config  # noqa: E402

EVAL_LAYOUT_SEED = 1          # held-out hallways (training generates its set with layout seed 0)
CPU_DEFAULT_NUM_ENVS = 16


def parse(argv=None):
    p = StrictParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p, num_envs_default=None)
    p.set_defaults(layout_seed=EVAL_LAYOUT_SEED)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=str, nargs="+",
                     help="warpcrowd checkpoint (model_<it>.pt), exported policy.pt, or a directory of them such as "
                          "checkpoints/h200_5m_look_tied (its newest model_<it>.pt); several: their ensemble, the "
                          "mean of their actions (warpcrowd.ensemble), evaluated with the first one's config")
    src.add_argument("--baseline", type=str, choices=BASELINES,
                     help="reference controller instead of a policy (warpcrowd/baselines.py)")
    p.add_argument("--baseline_param", type=str, action="append", default=[], metavar="KEY=VALUE",
                   help="a baseline's parameter, e.g. --baseline_param margin_m=0.6 (repeatable; values as JSON; "
                        "warpcrowd.baselines.baseline_params lists them)")
    p.add_argument("--trials", type=int, default=360, help="number of trials (paper: 360), spread over 9 levels")
    p.add_argument("--out", type=str, default=None, help="write results JSON here")
    p.add_argument("--plots", type=str, default=None, help="write PNG plots into this folder")
    p.add_argument("--episode_length_s", type=float, default=None, help="time limit per trial [s] (default 30)")
    add_set_arg(p, example="task.goal_distance_m=4")
    p.add_argument("--example_trial", type=int, default=None,
                   help="trial whose trajectories go into the JSON and the trajectory plot "
                        "(default: the first trial at 1.0 p/m^2)")
    p.add_argument("--mirror", action="store_true",
                   help="run the controller's mirror image (warpcrowd.mirror): weights that learned a right-hand "
                        "crowd, for one that keeps left (--set crowd.traffic_side=left)")
    p.add_argument("--no_progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def parse_baseline_params(baseline: str | None, items: list[str]) -> dict:
    """``--baseline_param KEY=VALUE`` items as keyword arguments of the baseline (values parsed as JSON)."""
    if items and baseline is None:
        raise ConfigError("--baseline_param needs --baseline (a checkpoint has no parameters to set)")
    if not items:
        return {}
    allowed = baseline_params(baseline)
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--baseline_param {item!r}: expected KEY=VALUE, e.g. margin_m=0.6")
        if key not in allowed:
            raise ConfigError(f"--baseline_param {key!r}: baseline {baseline} has no such parameter; "
                              f"allowed {sorted(allowed)}")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            raise ConfigError(f"--baseline_param {item!r}: the value is not JSON (a number or a list)") from None
    return out


def _member_name(path: str) -> str:
    """A checkpoint's name in the method string: the file, with its folder where the file name is generic."""
    name = os.path.basename(path)
    if name.startswith("model_") or name == "policy.pt":
        name = f"{os.path.basename(os.path.dirname(os.path.abspath(path)))}/{name}"
    return name


def _one_or_list(items: list):
    return None if not items else items[0] if len(items) == 1 else items


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_writable(flag: str, path: str, folder: bool) -> None:
    """A ConfigError now, not after every trial ran: ``path`` (``folder``: a folder, else a file) is in the way of
    an existing folder / file, or its nearest existing parent is a file or not writable (missing parents are made)."""
    if os.path.isdir(path) and not folder:
        raise ConfigError(f"{flag} {path!r} is a directory; give the path of the JSON file to write")
    if os.path.exists(path) and not os.path.isdir(path) and folder:
        raise ConfigError(f"{flag} {path!r} is an existing file; give a folder (made if missing)")
    check_parent_writable(flag, path)


def main(argv=None):
    args = parse(argv)
    git_commit, git_dirty = code_state()              # read at the start: a commit made while it runs is not its code
    code_sha256 = code_digest()
    if args.trials < 1:
        raise ConfigError(f"--trials={args.trials} is out of range; allowed >= 1")
    if args.example_trial is not None and not 0 <= args.example_trial < args.trials:
        raise ConfigError(f"--example_trial={args.example_trial} is out of range; allowed 0 .. {args.trials - 1} "
                          f"(a trial of the {args.trials})")
    if args.out:
        _check_writable("--out", args.out, folder=False)
    if args.plots:
        _check_writable("--plots", args.plots, folder=True)
    checkpoints = resolve_checkpoints(args.checkpoint) if args.checkpoint else []
    bparams = parse_baseline_params(args.baseline, args.baseline_param)
    if args.mirror and args.baseline is not None:
        raise ConfigError(MIRROR_NEEDS_CHECKPOINT)
    if args.num_envs is None:
        from warpcrowd.device import resolve_device

        dev = resolve_device(args.device)
        args.num_envs = min(args.trials, 360 if dev.startswith("cuda") else CPU_DEFAULT_NUM_ENVS)

    def episode_length(cfg):
        if args.episode_length_s is not None:
            cfg.task.episode_length_s = args.episode_length_s

    cfg, differences = run_config(args, checkpoints, "evaluated", adjust=episode_length)

    import numpy as np
    import torch

    from warpcrowd import evaluation as ev
    from warpcrowd.baselines import make_baseline
    from warpcrowd.device import machine_info, numerics_info
    from warpcrowd.task import WarpCrowdEnv

    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    t0 = time.perf_counter()
    env = WarpCrowdEnv(cfg)
    cfg.task.density_levels_ppm2 = list(ev.DENSITY_LEVELS_PPM2)
    specs = ev.trial_grid(args.trials, cfg.seed, len(env.layouts), env.episodes.episodes_per_layout)
    if checkpoints:
        from warpcrowd.ensemble import averaged

        policy = averaged([ev.load_policy(path, env) for path in checkpoints])
        method = (f"checkpoint:{os.path.basename(checkpoints[0])}" if len(checkpoints) == 1
                  else "ensemble:" + "+".join(map(_member_name, checkpoints)))
    else:
        try:
            policy = make_baseline(args.baseline, env, **bparams)
        except ValueError as e:
            raise ConfigError(f"--baseline_param: {e}") from None
        method = f"baseline:{args.baseline}" + (
            "(" + ", ".join(f"{k}={v}" for k, v in sorted(bparams.items())) + ")" if bparams else "")
    if args.mirror:
        from warpcrowd.mirror import mirrored

        policy = mirrored(policy)
        method += "+mirror"
    example = args.example_trial
    if example is None:
        example = next((s.trial for s in specs if abs(s.density_ppm2 - 1.0) < 1e-9), specs[0].trial)
    print(f"[warpcrowd] {method}: {len(specs)} trials on {env.device} in waves of {cfg.num_envs} worlds, "
          f"{len(env.layouts)} hallways, up to {cfg.crowd.max_pedestrians} people per world; "
          f"set-up {time.perf_counter() - t0:.1f} s", flush=True)
    t1 = time.perf_counter()
    out = ev.evaluate(env, policy, specs, progress=not args.no_progress, desc=method, example_trial=example)
    wall = time.perf_counter() - t1
    summary = ev.summarize_all(out["trials"])
    print(ev.format_table(summary, title=f"Table 1 ({method}, {len(specs)} trials; paper: 360 trials)"))
    n_clamped = sum(1 for r in out["trials"]
                    if r["num_pedestrians"] < round(r["density"] * float(env.world.layout_free_area_host[r["layout"]])))
    if n_clamped:
        print(f"[warpcrowd] note: {n_clamped} trials got fewer people than their density asks for "
              f"(--max_pedestrians {cfg.crowd.max_pedestrians}); see density_effective_ppm2 in the JSON")
    print(f"[warpcrowd] {len(specs)} trials in {wall:.1f} s ({wall / len(specs):.2f} s per trial); "
          f"health {out['health']}")
    results = {
        "meta": {
            "command": "python train/eval.py " + shlex.join(sys.argv[1:] if argv is None else list(argv)),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "device": str(env.device), "card": machine_info(str(env.device))[0], "versions": ev.versions(),
            "numerics": numerics_info(),
            "git_commit": git_commit, "git_code_modified": git_dirty, "code_sha256": code_sha256,
            "method": method, "baseline_params": bparams,
            # one checkpoint: its path and hash; an ensemble: the lists, in the order given
            "checkpoint": _one_or_list(checkpoints), "checkpoint_sha256": _one_or_list(list(map(_sha256, checkpoints))),
            "seed": cfg.seed, "num_trials": len(specs), "num_envs": cfg.num_envs,
            "density_levels_ppm2": list(ev.DENSITY_LEVELS_PPM2),
            "level_order": list(ev.LEVEL_ORDER),
            "trial_grid": "trial k: density level LEVEL_ORDER[k % 9]; j = k // 9; layout = j % L; episode = "
                          "default_rng([seed, j]).integers(E); rng_key = default_rng([seed, k, 1]).integers(2**31 - 1)",
            "layouts": [lay.name for lay in env.layouts], "episodes_per_layout": env.episodes.episodes_per_layout,
            "health": out["health"], "config": cfg.to_dict(), "differs_from_training": differences,
        },
        "paper_table1": ev.PAPER_TABLE1,
        "summary": summary,
        "trials": out["trials"],
        "example_trajectory": out["example_trajectory"],
    }
    if args.out:
        ev.write_json_atomic(results, args.out)
        print(f"[warpcrowd] wrote {args.out}")
    if args.plots:
        from warpcrowd.plots import write_plots

        paths = write_plots([ev.to_jsonable(results)], args.plots, labels=[method])
        print(f"[warpcrowd] plots: {', '.join(paths)}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
