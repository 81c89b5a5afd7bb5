"""Does learning work? Train briefly, then compare the policy with a uniformly random one.

    python benchmarks/learning.py --device cpu --num_envs 16 --density 0.0 --iterations 30 \
        --json benchmarks/results/learning_cpu.json

Both policies are rolled out for ``--eval_steps`` control steps in the same worlds (same seed); reported
are the mean return of finished episodes, the goal rate (episodes that reached the goal / finished), the
blind-motion rate (moving steps, faster than 0.2 m/s, in a direction no camera sees / moving steps) and the
median over the moving steps of the robot's signed distance from its episode's A* path (left positive, as the
evaluation's ``path_offset_m``): with ``--set task.lane_offset_m=0.4`` a robot on the moved path reads -0.4 m in a
right-hand crowd. ``--set``
changes any config field, e.g. ``--set reward.blind_motion=-0.2`` to see what a reward term teaches.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def rollout(env, policy, steps):
    import numpy as np
    import torch

    from warpcrowd.rewards import BLIND_SAFE_SPEED_MPS, blind_speed

    ret = torch.zeros(env.num_envs, device=env.device)
    returns, reached, violations = [], 0, 0
    geom = env.path_geometry
    offsets, offset_mask = [], []                # on the device (no sync per step: masked once at the end)
    moving = blind = torch.zeros((), dtype=torch.long, device=env.device)   # counted on the device, read once
    cam_yaw = torch.tensor(env.depth.rig.yaw_offsets_rad, device=env.device)
    obs = env.get_observations()
    for _ in range(steps):
        with torch.inference_mode():            # as rsl-rl's rollout: env tensors are inference tensors
            a = policy(obs)
            obs, r, d, _ = env.step(a)
            pose, vel = env.robot_pose()         # after the step (a reset world: its first pose, standing)
            mov = torch.linalg.norm(vel[:, :2], dim=-1) > BLIND_SAFE_SPEED_MPS
            moving = moving + mov.sum()
            blind = blind + (blind_speed(vel[:, :2], pose[:, 2], cam_yaw, 0.5 * env.depth.rig.hfov_rad)
                             > BLIND_SAFE_SPEED_MPS).sum()
            offsets.append(geom.astar_offset_m(pose[:, :2], geom.rows()))   # evaluation.path_offset_m's sign
            offset_mask.append(mov)
        ret += r
        done = d.bool()
        if done.any():
            returns += ret[done].tolist()
            reached += int(env.last_reached[done].sum())
            violations += int(env.last_violation[done].sum())
            ret[done] = 0.0
    offsets = torch.cat(offsets)[torch.cat(offset_mask)].cpu().numpy() if offsets else np.zeros(0)
    n = max(len(returns), 1)
    return {"episodes": len(returns), "mean_return": sum(returns) / n, "goal_rate": reached / n,
            "violation_rate": violations / n, "blind_motion_rate": int(blind) / max(int(moving), 1),
            "astar_offset_median_m": float(np.median(offsets)) if len(offsets) else None}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, allow_abbrev=False)
    p.add_argument("--device", default=None)
    p.add_argument("--num_envs", type=int, default=16)
    p.add_argument("--density", type=float, default=0.0)
    p.add_argument("--max_pedestrians", type=int, default=4)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--eval_steps", type=int, default=400)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    from warpcrowd.cli import add_set_arg, apply_overrides
    add_set_arg(p, "reward.blind_motion=-0.2")
    args = p.parse_args(argv)
    from warpcrowd.device import code_digest, code_state, machine_info
    git_commit, git_dirty = code_state()
    code_sha256 = code_digest()

    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from benchmarks.throughput import write_json
    from warpcrowd.checkpoint import WarpCrowdRunner
    from warpcrowd.config import CrowdConfig, SceneConfig, WarpCrowdConfig
    from warpcrowd.policy import make_runner_cfg
    from warpcrowd.task import WarpCrowdEnv

    torch.manual_seed(args.seed)
    cfg = WarpCrowdConfig(num_envs=args.num_envs, device=args.device, seed=args.seed, scene=SceneConfig(num_layouts=8),
                          crowd=CrowdConfig(max_pedestrians=args.max_pedestrians, density_ppm2=args.density))
    apply_overrides(cfg, args.set)
    env = WarpCrowdEnv(cfg)
    g = torch.Generator(device=env.device).manual_seed(args.seed)
    rand = rollout(env, lambda o: torch.rand((env.num_envs, 3), device=env.device, generator=g) * 2 - 1,
                   args.eval_steps)
    print("random:", rand, flush=True)
    log_dir = os.path.join(tempfile.gettempdir(), "warpcrowd_learning_bench")
    runner = WarpCrowdRunner(env, make_runner_cfg(cfg.train), log_dir=log_dir, device=env.device)
    t = time.perf_counter()
    runner.learn(args.iterations)
    train_s = time.perf_counter() - t
    policy = runner.get_inference_policy(env.device)
    trained = rollout(env, policy, args.eval_steps)
    print("trained:", trained, f"({train_s:.0f} s of training)", flush=True)
    out = {"date": datetime.date.today().isoformat(), "command": "python " + " ".join(sys.argv),
           "device": env.device, "card": machine_info(env.device)[0],
           "git_commit": git_commit, "git_code_modified": git_dirty, "code_sha256": code_sha256,
           "iterations": args.iterations, "control_steps": args.iterations * args.num_envs * cfg.train.num_steps_per_env,
           "train_wall_s": round(train_s, 1), "random": rand, "trained": trained}
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
