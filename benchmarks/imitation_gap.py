"""How far a trained policy's actions are from the privileged dwa planner's, on the policy's own states.

    python benchmarks/imitation_gap.py --checkpoint A/model_50.pt --checkpoint B/model_50.pt \
        --num_envs 16 --steps 400 --out benchmarks/results/imitation_gap_cpu.json

Each checkpoint's actor (its mean action, as evaluated) drives its training config's crowd and hallways
(``warpcrowd.trained.rollout_cfg``, ``--num_envs`` worlds on ``--device``) for ``--steps`` control steps, while the
env labels every state with what ``dwa`` at ``--margin_m`` commands there (the ``expert_actions`` group that
``train.imitation_coef`` trains on). Reported per action (speed, motion heading, camera turn; the camera action is
ignored by a robot whose camera follows its motion) the mean squared difference from the label, as the imitation loss
counts it, with a 95 % bootstrap interval over the worlds; and the commanded speed [m/s] of both where dwa waits
(commands under ``WAIT_SPEED_MPS``) and where it drives. A policy never trained on the labels gives the gap that
training with them has to close, and the split says which part of the planner's behaviour a student took over.

    python benchmarks/imitation_gap.py --fit --num_envs 16 --steps 1500 --out benchmarks/results/imitation_fit_cpu.json

``--fit`` asks whether the labels can be learned at all from what a privileged student reads. ``dwa`` drives the
worlds itself (no cameras rendered; its own actions plus Gaussian noise of ``--noise``, so that states off its path
are labelled too), every state is recorded with its label, and an MLP is fitted by least squares to the labels from
(a) the ``state``, ``waypoints`` and ``contact`` groups (what the depth policy reads besides its cameras) and (b)
those plus the ``privileged`` group (the 8 nearest people's positions and velocities). Worlds are split into
training and held-out ones (3:1); reported is the held-out squared distance per action and its share of the labels'
variance (1 - R^2). What (b) leaves is what a Gaussian mean of these inputs cannot take from ``dwa`` (the walls it
avoids, people beyond the 8th, and the jumps of its argmax).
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
    from warpcrowd.trained import rollout_cfg

    cfg = rollout_cfg(path, args.num_envs, args.device, args.seed)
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


def collect(args):
    """(X_basic, X_privileged, Y, world) from dwa driving ``args.num_envs`` worlds for ``args.steps`` steps."""
    import torch

    from warpcrowd.config import CrowdConfig, WarpCrowdConfig
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=args.num_envs, device=args.device, seed=args.seed,
                          crowd=CrowdConfig(density_ppm2=args.density))
    cfg.robot.heading_follows_motion = True
    cfg.train.imitation_coef, cfg.train.imitation_margin_m = 1.0, args.margin_m
    cfg.validate()
    env = WarpCrowdEnv(cfg, render_depth=False)
    g = torch.Generator(device="cpu").manual_seed(args.seed)
    obs = env.get_observations()
    xb, xp, y = [], [], []
    for _ in range(args.steps):
        basic = torch.cat([obs["state"], obs["waypoints"], obs["contact"]], 1)
        xb.append(basic)
        xp.append(torch.cat([basic, obs["privileged"]], 1))
        y.append(obs["expert_actions"])
        a = obs["expert_actions"] + args.noise * torch.randn(obs["expert_actions"].shape, generator=g)
        obs, _, _, _ = env.step(a.clamp(-1.0, 1.0))
    world = torch.arange(args.num_envs).repeat(args.steps)
    return torch.cat(xb), torch.cat(xp), torch.cat(y), world, env.health_counters()


def fit_mlp(x_train, y_train, x_test, y_test, epochs: int, seed: int = 0):
    """Held-out squared distance per action of an ELU MLP (256, 256) fitted by Adam to the labels."""
    import torch
    import torch.nn as nn

    torch.manual_seed(seed)
    mu, sd = x_train.mean(0), x_train.std(0).clamp(min=1e-6)
    net = nn.Sequential(nn.Linear(x_train.shape[1], 256), nn.ELU(), nn.Linear(256, 256), nn.ELU(),
                        nn.Linear(256, y_train.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    xt = (x_train - mu) / sd
    for _ in range(epochs):
        for idx in torch.randperm(len(xt)).split(512):
            loss = (net(xt[idx]) - y_train[idx]).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        return (net((x_test - mu) / sd) - y_test).pow(2).mean(0)


def fit_report(args) -> dict:
    t0 = time.perf_counter()
    xb, xp, y, world, health = collect(args)
    test = world % 4 == 3
    var = y[test].var(0)
    out = {"samples_train": int((~test).sum()), "samples_test": int(test.sum()), "label_variance": {}, "fits": {},
           "health": health, "density_ppm2": args.density, "noise": args.noise}
    for k, name in enumerate(ACTION_NAMES):
        out["label_variance"][name] = float(var[k])
    for inputs, x in (("state_waypoints_contact", xb), ("plus_privileged", xp)):
        mse = fit_mlp(x[~test], y[~test], x[test], y[test], args.epochs, args.seed)
        out["fits"][inputs] = {name: {"mse": float(mse[k]), "unexplained_share": float(mse[k] / var[k])}
                               for k, name in enumerate(ACTION_NAMES)}
        print(f"{inputs}: held-out MSE " + ", ".join(f"{n} {float(mse[k]):.3f} ({100 * float(mse[k] / var[k]):.0f} % "
                                                     f"of its variance)" for k, n in enumerate(ACTION_NAMES)), flush=True)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    return out


def provenance(args, argv) -> dict:
    """The result file's card, driver, code state and command, as the other benchmark tools record them."""
    from warpcrowd.device import code_state, machine_info, numerics_info

    commit, dirty = code_state()
    card, driver = machine_info(args.device)
    return {"benchmark": "imitation_gap", "card": card, "driver": driver, "git_commit": commit, "git_dirty": dirty,
            **({"numerics": numerics_info()} if args.device == "cpu" else {}), "device": args.device,
            "command": "python benchmarks/imitation_gap.py " + shlex.join(sys.argv[1:] if argv is None else argv),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", action="append", default=[], help="a checkpoint (repeat for several)")
    p.add_argument("--fit", action="store_true", help="fit the labels from dwa's own rollouts instead (see above)")
    p.add_argument("--density", type=float, default=1.0, help="--fit: persons/m^2")
    p.add_argument("--noise", type=float, default=0.2, help="--fit: std of the noise added to dwa's actions")
    p.add_argument("--epochs", type=int, default=30, help="--fit: passes over the training samples")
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
    meta = provenance(args, argv)
    if args.fit == bool(args.checkpoint):
        p.error("give --checkpoint (one or more) or --fit, not both")
    if args.fit:
        if not (0.0 <= args.noise <= 1.0) or args.epochs < 1 or not (0.0 <= args.density <= 4.0):
            p.error(f"--noise {args.noise} must be in [0, 1], --epochs {args.epochs} >= 1, --density {args.density} "
                    "in [0, 4]")
        if args.num_envs < 4:
            p.error(f"--num_envs {args.num_envs}: --fit holds out every fourth world, so it needs >= 4")
        report = fit_report(args)
        if args.out:
            with open(args.out, "w") as f:
                json.dump({**meta, **report}, f, indent=1)
            print(f"wrote {args.out}")
        return 0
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
        with open(args.out, "w") as f:
            json.dump({**meta, "runs": runs}, f, indent=1)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
