"""Train the contact-based crowd navigation policy with PPO (rsl-rl-lib 5.5.1).

    python train/run.py --num_envs 200            # the paper: 5M steps, density 1.0, 10 Hz / 100 Hz x 4
    python train/run.py --num_envs 4 --device cpu --max_iterations 2 --max_pedestrians 8   # a CPU smoke run
    python train/run.py --config benchmarks/results/calibration_cpu.json   # crowd from python -m warpcrowd.calibrate

Success looks like: a progress bar with control steps/s and an ETA, TensorBoard logs under
``--log_dir`` (losses, Episode/success, Episode/goal_reached, Episode/offset_to_traffic_side_m (the side of its
A* path the robot keeps, toward the crowd's side positive: the runs that keep right win, train/RESULTS.md),
Loss/aux, Perf/total_fps, ...; with
``--set constraint.multiplier_lr=2`` also Constraint/multiplier, the Lagrange multiplier on the violation rate),
``model_<it>.pt`` checkpoints written atomically, and at the end ``exported/policy.pt`` (TorchScript)
and ``exported/policy.onnx`` without the auxiliary heads.
"""

from __future__ import annotations

import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpcrowd.cli import (StrictParser, add_common_args, add_config_arg, add_set_arg, apply_overrides,  # noqa: E402
                           config_from_args, density_arg, run_main)
from warpcrowd.config import ConfigError, RandomizationConfig  # noqa: E402


def parse(argv=None):
    p = StrictParser(description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    add_common_args(p)
    add_config_arg(p)
    add_set_arg(p, example="reward.violation=-30")
    p.add_argument("--max_steps", type=int, default=None, help="control steps over all worlds (default 5,000,000)")
    p.add_argument("--max_iterations", type=int, default=None, help="PPO iterations (overrides --max_steps)")
    p.add_argument("--density", type=density_arg, default=None, help="persons/m^2: a value or LOW:HIGH (default 1.0)")
    p.add_argument("--log_dir", type=str, default=None, help="default logs/<date-time>")
    p.add_argument("--resume", type=str, default=None, help="checkpoint to continue from (iteration and optimizer)")
    p.add_argument("--init_from", type=str, default=None,
                   help="start from this checkpoint's weights (fresh optimizer, iteration 0); it may have fewer "
                        "cameras than this run (--set camera.extra_cameras='[\"rear\"]')")
    p.add_argument("--num_steps_per_env", type=int, default=None)
    p.add_argument("--save_interval", type=int, default=None, help="iterations between checkpoints (default 50)")
    p.add_argument("--mixed_precision", action="store_true", help="bf16 autocast in the learner")
    p.add_argument("--robot_mass_scale", type=density_arg, default=None, metavar="LOW:HIGH",
                   help="domain randomisation: robot mass x U(LOW, HIGH) per episode (default 1:1, off)")
    p.add_argument("--traction_scale", type=density_arg, default=None, metavar="LOW:HIGH",
                   help="domain randomisation: the drive's acceleration limits (linear, yaw) x U(LOW, HIGH) "
                        "(default 1:1, off)")
    p.add_argument("--depth_noise_scale", type=density_arg, default=None, metavar="LOW:HIGH",
                   help="domain randomisation: depth noise and dropout x U(LOW, HIGH) (default 1:1, off)")
    p.add_argument("--action_latency_prob", type=float, default=None,
                   help="domain randomisation: share of episodes whose actions act 0.1 s late (default 0)")
    p.add_argument("--no_export", action="store_true", help="skip the TorchScript/ONNX export at the end")
    p.add_argument("--cpu_workers", type=int, default=1,
                   help="CPU only: step the worlds in this many processes, one core each (Warp runs CPU kernels "
                        "on one thread; warpcrowd.sharded)")
    p.add_argument("--distributed", action="store_true",
                   help="multi-GPU: launch with torchrun; each rank uses cuda:LOCAL_RANK, its own seed and hallways")
    return p.parse_args(argv)


def main(argv=None):
    args = parse(argv)
    cfg = config_from_args(args)
    plan = None
    if args.distributed:
        from warpcrowd.distributed import plan_rank

        plan = plan_rank(cfg.seed, cfg.scene.layout_seed, cfg.device)
        cfg.device, cfg.seed, cfg.scene.layout_seed = plan.device, plan.seed, plan.layout_seed
    if args.max_steps is not None:
        cfg.train.max_steps = args.max_steps
    if args.num_steps_per_env is not None:
        cfg.train.num_steps_per_env = args.num_steps_per_env
    if args.save_interval is not None:
        cfg.train.save_interval = args.save_interval
    if args.mixed_precision:                          # a flag only switches on (a --config file may too)
        cfg.train.mixed_precision = True
    for name in RandomizationConfig.SCALE_LIMITS:
        if getattr(args, name) is not None:
            setattr(cfg.randomization, name, tuple(getattr(args, name)))
    if args.action_latency_prob is not None:
        cfg.randomization.action_latency_prob = args.action_latency_prob
    apply_overrides(cfg, args.set)                    # validates
    if args.max_iterations is not None and args.max_iterations < 1:
        raise ConfigError(f"--max_iterations={args.max_iterations} is out of range; allowed >= 1")
    for flag in ("resume", "init_from"):
        if getattr(args, flag) is not None and not os.path.isfile(getattr(args, flag)):
            raise ConfigError(f"--{flag} {getattr(args, flag)!r}: no such checkpoint file")
    if args.resume is not None and args.init_from is not None:
        raise ConfigError("--resume and --init_from exclude each other (continue a run, or start one from weights)")

    import torch
    from tqdm import tqdm

    from warpcrowd.checkpoint import WarpCrowdRunner
    from warpcrowd.policy import export_policy, make_runner_cfg
    from warpcrowd.task import make_env

    torch.manual_seed(cfg.seed)
    log_dir = args.log_dir or os.path.join("logs", time.strftime("%Y-%m-%d_%H-%M-%S"))
    if plan is not None and not plan.is_main:
        log_dir = None                                # rank 0 alone logs and writes checkpoints
    t0 = time.perf_counter()
    env = make_env(cfg, cpu_workers=args.cpu_workers)    # checks the count and the device
    if args.cpu_workers != 1:
        print(f"[warpcrowd] {cfg.num_envs} worlds in {args.cpu_workers} CPU processes {env.sizes}; "
              f"set-up {time.perf_counter() - t0:.1f} s", flush=True)
    else:
        print(f"[warpcrowd] {cfg.num_envs} worlds on {env.device}; {len(env.layouts)} hallways; "
              f"A* episode table {env.planning_time_s:.2f} s; set-up {time.perf_counter() - t0:.1f} s", flush=True)
    runner_cfg = make_runner_cfg(cfg.train)
    runner = WarpCrowdRunner(env, runner_cfg, log_dir=log_dir, device=env.device)
    steps_per_it = cfg.num_envs * cfg.train.num_steps_per_env
    if args.init_from:
        runner.init_from(args.init_from)
        print(f"[warpcrowd] weights from {args.init_from}")
    if args.resume:
        runner.load(args.resume)
        runner.current_learning_iteration += 1        # the saved iteration is complete
        print(f"[warpcrowd] resumed {args.resume} at iteration {runner.current_learning_iteration}")
    done_it = runner.current_learning_iteration
    total_it = args.max_iterations if args.max_iterations is not None else math.ceil(cfg.train.max_steps / steps_per_it)
    todo = max(total_it - done_it, 0)

    bar = tqdm(total=total_it * steps_per_it, initial=done_it * steps_per_it, unit="step", unit_scale=True,
               desc="PPO", dynamic_ncols=True, file=sys.stdout)
    original_log = runner.logger.log

    def log_with_progress(*a, **k):                   # rsl-rl has no progress callback: wrap its logger
        original_log(*a, **k)
        bar.update(steps_per_it)

    runner.logger.log = log_with_progress
    t_train = time.perf_counter()
    interrupted = False
    if todo:
        try:
            runner.learn(todo)
        except KeyboardInterrupt:                      # Ctrl-C / SIGINT: keep what was learned
            interrupted = True
            print("\n[warpcrowd] interrupted: saving the last completed iteration", flush=True)
    bar.close()
    todo = runner.current_learning_iteration + 1 - done_it if interrupted else todo
    wall = time.perf_counter() - t_train
    if log_dir is None:
        return 0
    final = os.path.join(log_dir, f"model_{runner.current_learning_iteration}.pt")
    if not os.path.exists(final):
        runner.save(final)
    print(f"[warpcrowd] {todo} iterations, {todo * steps_per_it:,} control steps in {wall:.1f} s "
          f"({todo * steps_per_it / max(wall, 1e-9):,.0f} steps/s); checkpoint {final}")
    print(f"[warpcrowd] health: {env.health_counters()}")
    env.close()                                       # the CPU worker processes, if any
    if not args.no_export:
        paths = export_policy(runner, os.path.join(log_dir, "exported"), trained_cfg=env.cfg.to_dict())
        print(f"[warpcrowd] exported {paths}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
