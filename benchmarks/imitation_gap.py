"""How far a trained policy's actions are from the privileged dwa planner's, on the policy's own states.

    python benchmarks/imitation_gap.py --checkpoint A/model_50.pt --checkpoint B/model_50.pt \
        --num_envs 16 --steps 400 --out benchmarks/results/imitation_gap_cpu.json

Each checkpoint's actor (its mean action, as evaluated) drives its training config's crowd and hallways
(``warpcrowd.trained.checkpoint_cfg``, ``--num_envs`` worlds on ``--device``) for ``--steps`` control steps, while the
env labels every state with what ``dwa`` at ``--margin_m`` commands there (the ``expert_actions`` group that
``train.imitation_coef`` trains on). Reported per action (speed, motion heading, camera turn; the camera action is
ignored by a robot whose camera follows its motion) the mean squared difference from the label, as the imitation loss
counts it, with a 95 % bootstrap interval over the worlds; and the commanded speed [m/s] of both where dwa waits
(commands under ``WAIT_SPEED_MPS``) and where it drives. A policy never trained on the labels gives the gap that
training with them has to close, and the split says which part of the planner's behaviour a student took over.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

ACTION_NAMES = ("speed", "heading", "camera")
WAIT_SPEED_MPS = 0.15          # between standing (0) and dwa's slowest moving candidate (0.3 m/s)


def speed_mps(actions, v_max: float):
    """The commanded speed [m/s] of actions (..., 3) (kernels/control.py: a0 = 2 v / v_max - 1)."""
    return (actions[..., 0].clamp(-1.0, 1.0) + 1.0) * 0.5 * v_max


def world_bootstrap_ci(per_world, n_boot: int = 2000, seed: int = 0):
    """95 % percentile interval of the mean of ``per_world`` (N,) over resamplings of the worlds."""
    import torch

    g = torch.Generator().manual_seed(seed)
    n = per_world.shape[0]
    means = torch.stack([per_world[torch.randint(0, n, (n,), generator=g)].mean() for _ in range(n_boot)])
    return [float(x) for x in torch.quantile(means, torch.tensor([0.025, 0.975]))]


def gap_summary(student, expert, v_max: float) -> dict:
    """The report's numbers from the student's and the planner's actions, both (T, N, 3) over the same states."""
    sq = (student.clamp(-1.0, 1.0) - expert).pow(2)                 # what the env executes is clamped to [-1, 1]
    out = {"mse": float(sq.mean()), "mse_ci95": world_bootstrap_ci(sq.mean(dim=(0, 2))), "per_action": {}}
    for k, name in enumerate(ACTION_NAMES):
        out["per_action"][name] = {"mse": float(sq[..., k].mean()), "mse_ci95": world_bootstrap_ci(sq[..., k].mean(0))}
    vs, ve = speed_mps(student, v_max), speed_mps(expert, v_max)
    wait = ve < WAIT_SPEED_MPS
    out["dwa_waits_share"] = float(wait.float().mean())
    for part, mask in (("where_dwa_waits", wait), ("where_dwa_drives", ~wait)):
        n = int(mask.sum())
        out[part] = {"steps": n, "speed_mps_policy": float(vs[mask].mean()) if n else None,
                     "speed_mps_dwa": float(ve[mask].mean()) if n else None,
                     "mse": float(sq[mask].mean()) if n else None}
    return out


def measure(path: str, args) -> dict:
    import torch

    from warpcrowd.evaluation import load_policy
    from warpcrowd.task import WarpCrowdEnv
    from warpcrowd.trained import checkpoint_cfg

    cfg = checkpoint_cfg(path)
    if cfg is None:
        raise SystemExit(f"imitation_gap.py: {path!r} stores no warpcrowd config to roll it out in")
    cfg.num_envs, cfg.device, cfg.seed = args.num_envs, args.device, args.seed
    cfg.train.imitation_coef, cfg.train.imitation_margin_m = 1.0, args.margin_m    # the env computes the labels
    cfg.validate()
    env = WarpCrowdEnv(cfg)
    policy = load_policy(path, env)
    obs = env.get_observations()
    student, expert = [], []
    t0 = time.perf_counter()
    for _ in range(args.steps):
        a = policy(obs)
        student.append(a)
        expert.append(obs["expert_actions"])
        obs, _, _, _ = env.step(a)
    wall = time.perf_counter() - t0
    out = gap_summary(torch.stack(student), torch.stack(expert), float(cfg.robot.max_speed_mps))
    out.update({"checkpoint": path, "wall_s": round(wall, 1), "health": env.health_counters(),
                "density_ppm2": cfg.crowd.density_ppm2, "heading_follows_motion": cfg.robot.heading_follows_motion})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", action="append", required=True, help="a checkpoint (repeat for several)")
    p.add_argument("--num_envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=400, help="control steps per world (10 Hz)")
    p.add_argument("--margin_m", type=float, default=0.2, help="dwa's clearance (train.imitation_margin_m)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the numbers as JSON")
    args = p.parse_args(argv)
    if args.num_envs < 1 or args.steps < 1:
        p.error(f"--num_envs {args.num_envs} and --steps {args.steps} must be >= 1")
    for path in args.checkpoint:
        if not os.path.isfile(path):
            p.error(f"--checkpoint {path!r}: no such file")
    runs = {}
    for path in args.checkpoint:
        r = measure(path, args)
        runs[path] = r
        pa = r["per_action"]
        w, d = r["where_dwa_waits"], r["where_dwa_drives"]
        fmt = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
        print(f"{path}: MSE {r['mse']:.3f} [{r['mse_ci95'][0]:.3f}, {r['mse_ci95'][1]:.3f}] (speed "
              f"{pa['speed']['mse']:.3f}, heading {pa['heading']['mse']:.3f}, camera {pa['camera']['mse']:.3f}); dwa "
              f"waits {100 * r['dwa_waits_share']:.1f} % of steps, there the policy commands {fmt(w['speed_mps_policy'])} "
              f"m/s (dwa {fmt(w['speed_mps_dwa'])}); elsewhere {fmt(d['speed_mps_policy'])} (dwa "
              f"{fmt(d['speed_mps_dwa'])}); {r['wall_s']} s", flush=True)
    if args.out:
        meta = {"command": "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv or sys.argv[1:])]),
                "date": datetime.date.today().isoformat(), "device": args.device}
        with open(args.out, "w") as f:
            json.dump({**meta, "runs": runs}, f, indent=1)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
