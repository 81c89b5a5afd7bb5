"""Play one episode of one world with a trained policy or a baseline; record it and/or watch it live.

    python train/play.py --baseline follow --density 1.0 --seed 3 --usd out/episode.usda --depth out/depth.npz
    python train/play.py --checkpoint logs/run/model_200.pt --density 1.4 --viewer viser
    python train/play.py --baseline social_force --scene my_hallway.usda --steps 50 --usd out/x.usda --device cpu

Success looks like: a one-line description of the trial (hallway, episode, density, people), then the outcome
(goal reached / violation / time-out, or still running after ``--steps``), the peak contact force against the
130 N threshold, the time taken, and the files written: ``--usd`` a time-sampled stage that usdview opens and
plays in real time (``usdview out/episode.usda``), ``--depth`` an ``.npz`` of the robot's depth frames plus
a PNG strip next to it. ``--viewer`` shows the run live through Newton's viewers (``null`` runs them
without output). Bad flags, a missing checkpoint, an unknown baseline or a bad scene file stop with one
clear line and exit status 2.

The trial is pinned like an evaluation trial (``WarpCrowdEnv.reset_trials``): ``--seed`` picks the hallway,
the episode (start, goal, A* path) and the crowd draw unless ``--layout`` / ``--episode`` name them. A checkpoint
is played on the robot it was trained on, as ``train/eval.py`` evaluates it (warpcrowd.trained: e.g. the camera
tied to the motion for ``checkpoints/h200_5m_look_tied``); the flags and ``--set`` go on top, and a setting that
then differs from training is named. Several checkpoints play their ensemble (the mean of their actions).
"""

from __future__ import annotations

import argparse
import difflib
import importlib.util
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpcrowd.cli import (MIRROR_NEEDS_CHECKPOINT, StrictParser, add_common_args, add_set_arg,  # noqa: E402
                           density_arg, user_errors)

import warp as wp  # noqa: E402

wp.config.log_level = wp.LOG_WARNING                   # no per-module load lines (Warp 1.19 has no config.quiet)

from warpcrowd.baselines import BASELINES as BASELINE_NAMES  # noqa: E402

VIEWERS = ("viser", "rerun", "gl", "null")
# what each live viewer needs beyond newton (module to import, pip requirement)
VIEWER_DEPS = {"viser": [("viser", "'viser>=1.1.1'")], "rerun": [("rerun", "rerun-sdk")],
               "gl": [("pyglet", "'pyglet>=2.1.6,<3'"), ("imgui_bundle", "imgui-bundle")], "null": []}


class PlayError(ValueError):
    """A request play.py cannot carry out; the message says what to change."""


def parse(argv=None):
    p = StrictParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p, num_envs_default=1)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--checkpoint", type=str, nargs="+", default=None,
                     help="trained policy checkpoint (model_<it>.pt, policy.pt, or a folder: its newest model_<it>.pt); "
                          "several: their ensemble, the mean of their actions")
    src.add_argument("--baseline", type=str, default=None, help=f"a scripted baseline: {', '.join(BASELINE_NAMES)}")
    p.add_argument("--density", type=density_arg, default=(1.0, 1.0),
                   help="persons/m^2 of the trial: a value, or LOW:HIGH drawn with --seed (default 1.0)")
    p.add_argument("--world", type=int, default=0, help="which world to play, record and show (default 0)")
    p.add_argument("--layout", type=int, default=None, help="hallway index (default: drawn with --seed)")
    p.add_argument("--episode", type=int, default=None, help="episode index within the hallway (default: drawn)")
    p.add_argument("--steps", type=int, default=None, help="stop after T control steps (default: one full episode)")
    p.add_argument("--usd", type=str, default=None,
                   help="write the episode as a time-sampled USD stage (.usda/.usd/.usdc)")
    p.add_argument("--depth", type=str, default=None, help="write the robot's depth frames (.npz) and a PNG strip")
    p.add_argument("--camera", type=str, default="front", help="camera for --depth (default front)")
    p.add_argument("--viewer", type=str, default=None, choices=VIEWERS, help="show the run live (Newton viewers)")
    p.add_argument("--mirror", action="store_true",
                   help="play the checkpoint's mirror image (warpcrowd.mirror), e.g. with --set crowd.traffic_side=left")
    p.add_argument("--no_progress", action="store_true", help="no progress bar")
    add_set_arg(p, example="crowd.traffic_side=left")
    return p.parse_args(argv)


# ------------------------------------------------------------------------------------------------ checks


def _baseline_names() -> tuple[str, ...]:
    if importlib.util.find_spec("warpcrowd.baselines") is None:
        return BASELINE_NAMES
    from warpcrowd import baselines

    return tuple(getattr(baselines, "BASELINES", getattr(baselines, "BASELINE_NAMES", BASELINE_NAMES)))


def _check_args(args, have_policy: bool):
    """Everything that can be checked before the (slow) environment build."""
    if not have_policy and args.checkpoint is None and args.baseline is None:
        raise PlayError(f"give a policy: --checkpoint PATH or --baseline NAME ({', '.join(BASELINE_NAMES)})")
    if args.checkpoint is not None:
        from warpcrowd.trained import resolve_checkpoints

        args.checkpoint = resolve_checkpoints(args.checkpoint)   # a folder: its newest model_N.pt; bad: ConfigError
        if importlib.util.find_spec("warpcrowd.evaluation") is None:
            raise PlayError("--checkpoint needs warpcrowd/evaluation.py (load_policy), which this checkout lacks")
    if args.baseline is not None:
        if importlib.util.find_spec("warpcrowd.baselines") is None:
            raise PlayError("--baseline needs warpcrowd/baselines.py (make_baseline), which this checkout lacks")
        names = _baseline_names()
        if args.baseline not in names:
            close = difflib.get_close_matches(args.baseline, names, n=1)
            raise PlayError(f"--baseline {args.baseline!r} is unknown; allowed {', '.join(names)}"
                            + (f" (did you mean {close[0]!r}?)" if close else ""))
    if args.mirror and args.checkpoint is None:
        raise PlayError(MIRROR_NEEDS_CHECKPOINT)
    if not 0 <= args.world < args.num_envs:
        raise PlayError(f"--world {args.world} is out of range; allowed [0, {args.num_envs - 1}] "
                        f"(--num_envs {args.num_envs})")
    if args.steps is not None and args.steps < 1:
        raise PlayError(f"--steps {args.steps} is out of range; allowed >= 1")
    if args.usd is not None and os.path.splitext(args.usd)[1].lower() not in (".usda", ".usd", ".usdc"):
        raise PlayError(f"--usd {args.usd!r} must end with .usda, .usd or .usdc")
    if args.depth is not None and os.path.splitext(args.depth)[1].lower() != ".npz":
        raise PlayError(f"--depth {args.depth!r} must end with .npz")
    for flag, path in (("--usd", args.usd), ("--depth", args.depth)):
        if path is not None and os.path.isdir(path):
            raise PlayError(f"{flag} {path!r} is a folder; give a file name")
    if args.viewer is not None:
        missing = [pip for mod, pip in VIEWER_DEPS[args.viewer] if importlib.util.find_spec(mod) is None]
        if missing:
            raise PlayError(f"--viewer {args.viewer} needs {' '.join(missing)}, which is not installed: "
                            f"pip install {' '.join(missing)}   (or use --viewer null / --usd)")
        if args.viewer == "gl" and sys.platform.startswith("linux") and not (
                os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise PlayError("--viewer gl needs a display (no DISPLAY set); use --viewer viser or rerun "
                            "(browser), or --usd and open the stage in usdview")


# ------------------------------------------------------------------------------------------------ parts


def _make_policy(args, env):
    if args.checkpoint is not None:
        from warpcrowd.ensemble import averaged
        from warpcrowd.evaluation import load_policy

        policy = averaged([load_policy(path, env) for path in args.checkpoint])
        name = ("checkpoint " if len(args.checkpoint) == 1 else "ensemble ") + " + ".join(args.checkpoint)
        if args.mirror:
            from warpcrowd.mirror import mirrored

            policy, name = mirrored(policy), name + " (mirrored)"
        return policy, name
    from warpcrowd.baselines import make_baseline

    try:
        return make_baseline(args.baseline, env), f"baseline {args.baseline}"
    except (KeyError, ValueError) as e:
        raise PlayError(f"--baseline {args.baseline!r}: {e}") from e


def _make_viewer(kind: str, env, world: int, steps: int):
    import newton.viewer as nv

    try:
        if kind == "null":
            viewer = nv.ViewerNull(num_frames=steps + 2)
        elif kind == "viser":
            viewer = nv.ViewerViser()
        elif kind == "rerun":
            viewer = nv.ViewerRerun()
        else:
            viewer = nv.ViewerGL()
    except ImportError as e:
        raise PlayError(f"--viewer {kind}: {e}") from e
    except Exception as e:  # no display, port in use, ...: say which viewer failed and why
        raise PlayError(f"--viewer {kind} could not start: {type(e).__name__}: {e}") from e
    viewer.set_model(env.world.model)
    viewer.set_visible_worlds([world])
    viewer.set_world_offsets((0.0, 0.0, 0.0))
    return viewer


def _trial_path(env, layout: int, episode: int):
    """(n, 2) A* path [m] of the trial (layout, episode) from the env's cached episode table; the goal is its end."""
    ep = env.episodes
    return ep.path_xy[layout, episode, : int(ep.path_len[layout, episode])]


def _path_lines(path_xy, device):
    """Start and end points (vec3 arrays) of the path's segments, 2 cm above the floor, for a viewer."""
    import numpy as np
    import warp as wp

    p3 = np.concatenate([path_xy, np.full((len(path_xy), 1), 0.02)], axis=1).astype(np.float32)
    return wp.array(p3[:-1], dtype=wp.vec3, device=device), wp.array(p3[1:], dtype=wp.vec3, device=device)


def _draw_trials(args, env, rng):
    """Host arrays (layout, episode, rng_key, density) of length N for ``reset_trials``."""
    import numpy as np

    N, L, E = env.num_envs, len(env.layouts), env.world.num_episodes
    layout = rng.integers(0, L, size=N).astype(np.int32)
    episode = rng.integers(0, E, size=N).astype(np.int32)
    key = rng.integers(0, 2**31 - 1, size=N).astype(np.int32)
    lo, hi = args.density
    density = (np.full(N, lo) if lo == hi else rng.uniform(lo, hi, size=N)).astype(np.float32)
    if args.layout is not None:
        if not 0 <= args.layout < L:
            raise PlayError(f"--layout {args.layout} is out of range; allowed [0, {L - 1}] ({L} hallways)")
        layout[args.world] = args.layout
    if args.episode is not None:
        if not 0 <= args.episode < E:
            raise PlayError(f"--episode {args.episode} is out of range; allowed [0, {E - 1}]")
        episode[args.world] = args.episode
    return layout, episode, key, density


# ------------------------------------------------------------------------------------------------ play


def trial_config(args):
    """The trial's config: a checkpoint's training robot and physics (warpcrowd.trained.protocol_base, as in
    train/eval.py), the flags over it, then ``--set``; a dynamics setting that differs from training is named."""
    from warpcrowd.trained import run_config

    return run_config(args, args.checkpoint or [], "played")[0]


def play(args, policy=None) -> dict:
    """Run the trial described by ``args`` (see ``parse``); ``policy`` (obs TensorDict -> (N, 3) actions)
    overrides --checkpoint / --baseline. Returns the summary dict that is printed."""
    _check_args(args, policy is not None)
    cfg = trial_config(args)

    import numpy as np
    import torch
    from tqdm import tqdm

    from warpcrowd.recording import DepthRecorder, PreResetTap, UsdRolloutRecorder
    from warpcrowd.task import WarpCrowdEnv, load_layouts

    layouts = load_layouts(cfg.scene)                 # StageError names a bad --scene file
    t_setup = time.perf_counter()
    env = WarpCrowdEnv(cfg, layouts=layouts)
    if policy is not None:
        policy_name = getattr(policy, "__name__", type(policy).__name__)
    else:
        policy, policy_name = _make_policy(args, env)
    w = args.world
    rng = np.random.default_rng(cfg.seed)
    layout, episode, key, density = _draw_trials(args, env, rng)
    obs = env.reset_trials(layout, episode, key, density)
    world = env.world
    n_people = int(world.world_num_peds.numpy()[w])
    lay = env.layouts[int(layout[w])]
    path_xy = _trial_path(env, int(layout[w]), int(episode[w]))
    T = args.steps if args.steps is not None else env.max_episode_length
    print(f"[play] world {w}: {lay.name} ({lay.kind}), episode {int(episode[w])}, density {float(density[w]):.2f} "
          f"p/m^2 ({n_people} people), seed {cfg.seed}, {policy_name}; {env.device}, set-up "
          f"{time.perf_counter() - t_setup:.1f} s", flush=True)

    terminal = {}

    def capture_terminal():
        pose, _ = env.robot_pose()
        terminal["pose"] = pose[w].cpu().numpy()

    tap = PreResetTap(world, w, capture_terminal)
    usd = UsdRolloutRecorder(env, w, path=args.usd) if args.usd else None
    depth = DepthRecorder(env, w, path=args.depth, camera=args.camera) if args.depth else None
    viewer = None
    try:
        if args.viewer:
            viewer = _make_viewer(args.viewer, env, w, T)
            starts, ends = _path_lines(path_xy, env.world.model.device)
        live = args.viewer not in (None, "null")

        def show(t):
            if viewer is None:
                return True
            viewer.begin_frame(t * env.step_dt)
            viewer.log_state(world.state_0)
            viewer.log_lines("path", starts, ends, (0.9, 0.2, 0.9))
            viewer.end_frame()
            return viewer.is_running()

        for rec in (usd, depth):
            if rec is not None:
                rec.record(0)
        show(0)
        thr = cfg.contact.pain_threshold_N
        peak = contact_s = impulse = 0.0
        outcome, steps_done = "running", 0
        bar = tqdm(total=T, unit="step", desc="play", dynamic_ncols=True, leave=False, file=sys.stderr,
                   disable=args.no_progress)
        t_run = time.perf_counter()
        for t in range(T):
            tick = time.perf_counter()
            with torch.inference_mode():
                actions = policy(obs)
            actions = torch.as_tensor(actions, dtype=torch.float32, device=env.device)
            obs, _rew, dones, extras = env.step(actions)
            steps_done = t + 1
            bar.update(1)
            # this step's contact numbers of world w (the world arrays survive a reset inside step)
            step_peak = float(world.peak_force_N.numpy()[w])
            peak = max(peak, step_peak)
            contact_s += env.step_dt * float(world.num_peds_in_contact.numpy()[w] > 0)
            impulse += float(world.impulse_Ns.numpy()[w])
            if usd is not None:
                usd.record(t + 1)
            if bool(dones[w]):
                if bool(extras["time_outs"][w]):
                    outcome = "physics_blowup" if int(world.bad_world.numpy()[w]) else "timeout"
                else:
                    outcome = "violation" if step_peak > thr else "goal_reached"
                break
            if depth is not None:
                depth.record(t + 1)
            if not show(t + 1):
                outcome = "viewer_closed"
                break
            if live:                              # a live viewer plays in real time, not faster
                time.sleep(max(0.0, env.step_dt - (time.perf_counter() - tick)))
        wall = time.perf_counter() - t_run
        bar.close()
        pose = terminal.get("pose")
        if pose is None:
            pose = env.robot_pose()[0][w].cpu().numpy()
        goal = path_xy[-1]
        goal_dist = float(math.hypot(pose[0] - goal[0], pose[1] - goal[1]))
    finally:
        written = {}
        if usd is not None:                           # recorders first: their reset taps sit on top of ours
            written["usd"] = (usd.close(), len(usd.frames))
        if depth is not None:
            written["depth"] = (depth.close(), len(depth.frames))
        tap.remove()
        if viewer is not None:
            viewer.close()
    summary = dict(outcome=outcome, success=outcome not in ("violation", "physics_blowup"),
                   reached_goal=outcome == "goal_reached", peak_force_N=peak, pain_threshold_N=thr,
                   time_s=steps_done * env.step_dt, steps=steps_done, time_in_contact_s=contact_s,
                   impulse_Ns=impulse, goal_distance_m=goal_dist, layout=lay.name, layout_index=int(layout[w]),
                   episode=int(episode[w]), density_ppm2=float(density[w]), num_pedestrians=n_people,
                   seed=cfg.seed, world=w, policy=policy_name, wall_s=wall,
                   usd=str(written["usd"][0]) if "usd" in written else None,
                   depth=str(written["depth"][0]) if "depth" in written else None,
                   depth_png=str(depth.png) if depth is not None and depth.png and written["depth"][0] else None,
                   health=env.health_counters())
    _print_summary(summary, written)
    return summary


def _print_summary(s: dict, written: dict):
    what = {"goal_reached": "goal reached", "violation": f"VIOLATION (> {s['pain_threshold_N']:.0f} N)",
            "timeout": "time limit, no violation", "physics_blowup": "physics blow-up (world reset)",
            "running": "still running", "viewer_closed": "viewer closed"}[s["outcome"]]
    verdict = "success" if s["success"] else "failure"
    if s["outcome"] in ("running", "viewer_closed"):
        verdict += " so far"
    print(f"[play] outcome: {what} after {s['time_s']:.1f} s ({s['steps']} steps): {verdict}; "
          f"goal distance {s['goal_distance_m']:.2f} m")
    print(f"[play] peak contact force {s['peak_force_N']:.1f} N ({s['peak_force_N'] / s['pain_threshold_N']:.2f} x "
          f"{s['pain_threshold_N']:.0f} N); in contact {s['time_in_contact_s']:.1f} s; "
          f"impulse {s['impulse_Ns']:.2f} N s")
    files = []
    if "usd" in written:
        files.append(f"{written['usd'][0]} ({written['usd'][1]} frames)")
    if "depth" in written:
        files.append(f"{written['depth'][0]} + {s['depth_png']} ({written['depth'][1]} frames)")
    rate = s["steps"] / max(s["wall_s"], 1e-9)
    print(f"[play] {'wrote ' + ', '.join(files) + '; ' if files else ''}{s['wall_s']:.1f} s wall ({rate:.1f} steps/s)",
          flush=True)


def main(argv=None, policy=None) -> int:
    """CLI entry: exit status 0 on success; 2 (SystemExit) for bad flags or an impossible request."""
    args = parse(argv)                                 # argparse exits 2 on a bad flag, with a suggestion
    try:
        play(args, policy=policy)
    except (PlayError, *user_errors()) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
