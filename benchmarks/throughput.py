"""Control steps per second of warpcrowd: simulation, simulation + depth, end-to-end PPO training.

    python benchmarks/throughput.py --num_envs 256 1024 4096 --density 0.0 1.0 1.6 --modes sim sim_depth train \
        --json benchmarks/results/throughput_h100.json

One control step = 40 physics substeps (crowd drive, robot drive, contact, collide every 4, XPBD) + contact
reduction + guard + rewards/terminations + masked resets + (depth render + noise + history) + labels +
observation assembly. ``sim`` skips only the depth render. ``train`` runs rsl-rl PPO iterations end to end
(rollout + update) and counts control steps per wall second.
A per-stage breakdown is measured in a separate eager pass with a device synchronisation around each stage
(so its sum exceeds the graph-replayed step time; it shows where the time goes, not the step time).
Results are written with the card, driver, versions, date and command.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cpu_times():
    """(steal, total) jiffies of all CPUs from /proc/stat (Linux; None elsewhere): time the hypervisor gave to
    other guests shows up as steal, and a CPU figure measured under steal is not this machine's speed."""
    try:
        with open("/proc/stat") as f:
            vals = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return vals[7] if len(vals) > 7 else 0, sum(vals)


def versions():
    import newton
    import rsl_rl  # noqa: F401
    import torch
    import warp as wp
    from importlib.metadata import version

    return {"warp": wp.__version__, "newton": newton.__version__, "torch": torch.__version__,
            "rsl_rl": version("rsl-rl-lib"), "python": platform.python_version()}


def make_cfg(num_envs, density, device, peds, iters):
    from warpcrowd.config import CrowdConfig, PhysicsConfig, SceneConfig, WarpCrowdConfig

    return WarpCrowdConfig(num_envs=num_envs, device=device, scene=SceneConfig(num_layouts=16),
                           crowd=CrowdConfig(max_pedestrians=peds, density_ppm2=density),
                           physics=PhysicsConfig(xpbd_iterations=iters))


def sync(device):
    import warp as wp

    wp.synchronize_device(device)


def time_env(env, steps):
    import torch

    a = torch.zeros((env.num_envs, 3), device=env.device)
    g = torch.Generator(device=env.device).manual_seed(0)
    for _ in range(3):                                   # warm-up: compile, capture the graph
        env.step(torch.rand((env.num_envs, 3), device=env.device, generator=g) * 2 - 1)
    sync(env.device)
    t = time.perf_counter()
    for _ in range(steps):
        a.uniform_(-1, 1, generator=g)
        env.step(a)
    sync(env.device)
    return steps * env.num_envs / (time.perf_counter() - t)


def stage_breakdown(env, reps=3):
    """Milliseconds per control step of each stage, eager with a sync around each (see module doc)."""
    import torch
    import warp as wp

    w, dev = env.world, env.device
    st = {k: 0.0 for k in ("crowd_drive", "robot_drive_contact", "collide", "solve", "contact_reduction",
                           "depth", "labels_obs_reward_reset")}

    def timed(key, fn):
        sync(dev)
        t = time.perf_counter()
        fn()
        sync(dev)
        st[key] += (time.perf_counter() - t) * 1e3

    a = torch.zeros((env.num_envs, 3), device=dev)
    for _ in range(reps):
        w.set_actions(wp.from_torch(a))
        w.zero_step_accumulators()
        for sub in range(w.substeps_per_control):
            s0, s1 = w.state_0, w.state_1
            if sub % w.collide_every == 0:
                timed("crowd_drive", lambda: w._crowd_drive(s0))
                timed("collide", lambda: w.pipe.collide(s0, w.contacts))
            timed("robot_drive_contact", lambda: w._substep_forces(s0))
            timed("solve", lambda: w.solver.step(s0, s1, w.control, w.contacts, w.dt))
            w.state_0, w.state_1 = s1, s0
        from kernels import contact as kcontact
        timed("contact_reduction", lambda: wp.launch(
            kcontact.reduce_contacts_per_world, dim=w.num_worlds, device=dev,
            inputs=[w.ped_peak_N, w.ped_peak_region, w.ped_peak_dir_robot, w.ped_contact_substeps,
                    env.cfg.contact.pain_threshold_N],
            outputs=[w.peak_force_N, w.peak_ped, w.peak_region, w.peak_dir_robot, w.num_peds_in_contact,
                     w.contact_substeps_max, w.force_ratio]))
        timed("depth", lambda: env.depth.update(w.state_0))
        timed("labels_obs_reward_reset", lambda: env._observations(torch.zeros(env.num_envs, dtype=torch.bool, device=dev)))
    return {k: v / reps for k, v in st.items()}


def kernel_profile(env, steps=2, top=25):
    """GPU milliseconds per control step of each kernel (summed over its launches), from Warp's CUDA activity
    timing over ``steps`` eager control steps (no CUDA graph, so every launch is recorded); the top ``top``."""
    import torch
    import warp as wp

    a = torch.zeros((env.num_envs, 3), device=env.device)
    graph, env.world._graph = env.world._graph, None
    use_graph, env.cfg.physics.cuda_graph = env.cfg.physics.cuda_graph, False
    try:
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
        for _ in range(steps):
            env.step(a)
        results = wp.timing_end()
    finally:
        env.world._graph, env.cfg.physics.cuda_graph = graph, use_graph
    per = {}
    for r in results:
        name = r.name.split("(")[0].removeprefix("forward kernel ").strip()
        ms, count = per.get(name, (0.0, 0))
        per[name] = (ms + r.elapsed, count + 1)
    ranked = sorted(per.items(), key=lambda kv: -kv[1][0])
    total = sum(ms for ms, _ in per.values())
    out = {"total_kernel_ms_per_step": round(total / steps, 3)}
    out.update({k: {"ms_per_step": round(ms / steps, 3), "launches_per_step": c // steps} for k, (ms, c) in ranked[:top]})
    return out


def time_train(env, iters, torch_compile_mode=None):
    from warpcrowd.checkpoint import WarpCrowdRunner
    from warpcrowd.policy import make_runner_cfg

    cfg = make_runner_cfg(env.cfg.train, torch_compile_mode=torch_compile_mode)
    runner = WarpCrowdRunner(env, cfg, log_dir=None, device=env.device)
    times = []
    original_log = runner.logger.log

    def log(*a, **k):                                     # rsl-rl times the rollout and the update of each iteration
        times.append((k["collect_time"], k["learn_time"]))
        original_log(*a, **k)

    runner.logger.log = log
    runner.learn(1)                                       # warm-up
    sync(env.device)
    times.clear()
    t = time.perf_counter()
    runner.learn(iters)
    sync(env.device)
    steps_per_s = iters * env.num_envs * cfg["num_steps_per_env"] / (time.perf_counter() - t)
    # rsl-rl's own clocks (no device sync at the boundary: queued rollout work can land in the update's share)
    stages = {"rollout_ms_per_iteration": 1e3 * sum(c for c, _ in times) / max(len(times), 1),
              "learner_ms_per_iteration": 1e3 * sum(lt for _, lt in times) / max(len(times), 1)}
    return steps_per_s, stages


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                allow_abbrev=False)
    p.add_argument("--num_envs", type=int, nargs="+", default=[256, 1024, 4096, 8192])
    p.add_argument("--density", type=float, nargs="+", default=[0.0, 1.0, 1.6])
    p.add_argument("--modes", nargs="+", default=["sim", "sim_depth", "train"], choices=["sim", "sim_depth", "train"])
    p.add_argument("--device", default=None)
    p.add_argument("--max_pedestrians", type=int, nargs="+", default=[48], help="pedestrian slots per world")
    p.add_argument("--xpbd_iterations", type=int, nargs="+", default=[4])
    p.add_argument("--steps", type=int, default=20, help="timed control steps per point")
    p.add_argument("--train_iters", type=int, default=3)
    p.add_argument("--breakdown", action="store_true", help="also measure the per-stage breakdown")
    p.add_argument("--learner", nargs="+", default=["fp32"], choices=["fp32", "bf16", "compile", "bf16_compile"],
                   help="train mode: learner variants (bf16 autocast, torch.compile 'default' mode)")
    p.add_argument("--cpu_workers", type=int, default=1,
                   help="CPU only: split the worlds over this many processes (warpcrowd.sharded.ShardedEnv)")
    p.add_argument("--kernel_profile", action="store_true",
                   help="CUDA only: time every kernel of a few eager control steps (wp.timing_begin), top 25 by time")
    p.add_argument("--json", default=None)
    from warpcrowd.cli import add_set_arg, apply_overrides

    add_set_arg(p, example="physics.park_kinematic=false")
    args = p.parse_args(argv)
    if args.cpu_workers < 1 or (args.cpu_workers > 1 and (args.breakdown or args.kernel_profile)):
        p.error(f"--cpu_workers={args.cpu_workers}: allowed >= 1, and 1 with --breakdown / --kernel_profile "
                "(they time one process's stages)")

    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from warpcrowd.device import machine_info, resolve_device
    from warpcrowd.task import make_env

    device = resolve_device(args.device)
    card, driver = machine_info(device)           # a --device cpu run on a GPU machine names the CPU
    out = {"card": card, "driver": driver, "date": datetime.date.today().isoformat(),
           "command": "python " + " ".join([os.path.relpath(sys.argv[0])] + sys.argv[1:]),
           "versions": versions(), "device": device, "results": []}
    points = [(n, rho, mode, peds, iters, lv) for peds in args.max_pedestrians for iters in args.xpbd_iterations
              for n in args.num_envs for rho in args.density for mode in args.modes
              for lv in (args.learner if mode == "train" else [None])]
    for n, rho, mode, peds, iters, learner in points:
        if device.startswith("cuda"):
            torch.cuda.reset_peak_memory_stats()
        cfg = make_cfg(n, rho, device, peds, iters)
        cfg.train.mixed_precision = learner in ("bf16", "bf16_compile")
        apply_overrides(cfg, args.set)                # validates
        t0 = time.perf_counter()
        env = make_env(cfg, render_depth=(mode != "sim"), cpu_workers=args.cpu_workers)
        build_s = time.perf_counter() - t0
        rec = {"mode": mode, "num_envs": n, "density": rho, "max_pedestrians": peds,
               "xpbd_iterations": iters, "build_s": round(build_s, 2)}
        if args.set:
            rec["overrides"] = list(args.set)
        if args.cpu_workers > 1:
            rec["cpu_workers"] = args.cpu_workers
        if mode == "train":
            rec["learner"] = learner
            rec["steps_per_s"], rec["stages_ms"] = time_train(
                env, args.train_iters, "default" if learner in ("compile", "bf16_compile") else None)
        else:
            t0 = cpu_times()
            rec["steps_per_s"] = time_env(env, args.steps)
            t1 = cpu_times()
            if t0 and t1 and not device.startswith("cuda") and t1[1] > t0[1]:
                rec["cpu_steal_fraction"] = round((t1[0] - t0[0]) / (t1[1] - t0[1]), 3)
        if args.breakdown and mode == "sim_depth":
            rec["stages_ms"] = stage_breakdown(env)
        if args.kernel_profile and mode != "train" and device.startswith("cuda"):
            try:
                rec["kernels_ms"] = kernel_profile(env)
            except Exception as e:  # noqa: BLE001 - a profiler that cannot run must not lose the point's timing
                rec["kernels_ms"] = {"error": f"{type(e).__name__}: {e}"}
        if device.startswith("cuda"):
            free, total = wp.get_device(device).free_memory, wp.get_device(device).total_memory
            rec["peak_mem_gb"] = round(max(torch.cuda.max_memory_allocated() / 1e9, (total - free) / 1e9), 3)
        rec["health"] = env.health_counters()
        print(json.dumps(rec), flush=True)
        out["results"].append(rec)
        env.close()
        del env
        import gc
        gc.collect()
        if args.json:                             # after every point: a run cut short keeps what it measured
            write_json(args.json, out)
    return out


def write_json(path, out):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(out, f, indent=1)
    os.replace(path + ".tmp", path)


if __name__ == "__main__":
    from warpcrowd.cli import run_main

    run_main(main)
