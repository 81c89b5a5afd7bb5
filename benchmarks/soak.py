"""Soak test: many control steps of random and adversarial actions at densities up to 2.0 p/m^2.

    python benchmarks/soak.py --device cuda --num_envs 4096 --steps 250 --json benchmarks/results/soak_gpu.json
    python benchmarks/soak.py --device cpu --num_envs 8 --steps 200 --json benchmarks/results/soak_cpu.json

Control steps = num_envs x steps (1,000,000 on the GPU line above). Per step, on the device:
  - no NaN / inf in any body state or observation group;
  - no active body outside its hallway (robot and torsos on the layout's grid, not in a blocked cell
    deeper than 0.15 m into a wall: people lean on walls, they must not pass them);
  - no pedestrian fallen over (torso tilt < 45 deg) and none tunnelled into the robot (torso axis closer
    to the robot's axis than 0.5 x (robot radius + torso radius));
  - contact force peaks finite.
Physics blow-ups caught by the step's detector are reset and counted (target 0). Host RSS and device memory
are sampled every ``--mem_every`` steps: a long run must not grow them.
Action schedules (per world, in turn): uniform random; saturated (+-1 held); sign flipping every step.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import resource
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def rss_mb():
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                allow_abbrev=False)
    p.add_argument("--device", default=None)
    p.add_argument("--num_envs", type=int, default=8)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--density", type=float, nargs=2, default=[0.0, 2.0], metavar=("LO", "HI"))
    p.add_argument("--max_pedestrians", type=int, default=64)
    p.add_argument("--mem_every", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    import numpy as np
    import torch
    import warp as wp
    from tqdm import tqdm

    wp.config.log_level = wp.LOG_WARNING
    from benchmarks.throughput import write_json
    from warpcrowd.config import CrowdConfig, WarpCrowdConfig
    from warpcrowd.device import machine_info
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=args.num_envs, device=args.device, seed=args.seed,
                          crowd=CrowdConfig(max_pedestrians=args.max_pedestrians, density_ppm2=args.density[0],
                                            density_range_ppm2=tuple(args.density)))
    env = WarpCrowdEnv(cfg)
    dev, N, w = env.device, env.num_envs, env.world
    L = len(env.layouts)
    occ = [torch.as_tensor(lay.occupancy, device=dev) for lay in env.layouts]
    H = max(o.shape[0] for o in occ)
    Wd = max(o.shape[1] for o in occ)
    occ_t = torch.ones((L, H, Wd), dtype=torch.uint8, device=dev)
    for i, o in enumerate(occ):
        occ_t[i, : o.shape[0], : o.shape[1]] = o
    # erode the free space by 0.15 m of tolerance: a cell counts as "inside a wall" only if deeply blocked
    origin = torch.as_tensor(np.stack([lay.grid_origin_xy for lay in env.layouts]), device=dev, dtype=torch.float32)
    res = float(env.layouts[0].resolution_m)
    tol_cells = int(round(0.15 / res))
    blocked = occ_t.float()
    k = 2 * tol_cells + 1
    deep = -torch.nn.functional.max_pool2d(-blocked[:, None], k, stride=1, padding=tol_cells)[:, 0] > 0.5
    g = torch.Generator(device=dev).manual_seed(args.seed)
    schedule = torch.arange(N, device=dev) % 3
    sat = torch.sign(torch.rand((N, 3), device=dev, generator=g) - 0.5)
    counts = {"nonfinite_state": 0, "nonfinite_obs": 0, "outside_hallway": 0, "fallen": 0, "tunnelled": 0,
              "nonfinite_force": 0}
    mem = []
    rb = wp.to_torch(w.robot_body).long()
    fb = wp.to_torch(w.ped_first_body).long()
    r_min = 0.5 * (cfg.robot.radius_m + cfg.pedestrian.torso_radius_m)
    t0 = time.perf_counter()
    for step in tqdm(range(args.steps), desc="soak", unit="step"):
        rnd = torch.rand((N, 3), device=dev, generator=g) * 2 - 1
        flip = sat * (1.0 if step % 2 == 0 else -1.0)
        a = torch.where((schedule == 0)[:, None], rnd, torch.where((schedule == 1)[:, None], sat, flip))
        obs, rew, dones, _ = env.step(a)
        bq, bqd = wp.to_torch(w.state_0.body_q), wp.to_torch(w.state_0.body_qd)
        counts["nonfinite_state"] += int((~torch.isfinite(bq).all(1) | ~torch.isfinite(bqd).all(1)).sum())
        counts["nonfinite_obs"] += int(sum((~torch.isfinite(v)).sum() for v in obs.values()))
        counts["nonfinite_force"] += int((~torch.isfinite(wp.to_torch(w.peak_force_N))).sum())
        active = wp.to_torch(w.ped_active).bool()
        lay = wp.to_torch(w.world_layout).long()
        pts = torch.cat([bq[rb][:, None, :2], bq[fb][..., :2]], 1)                 # (N, 1+P, 2)
        act = torch.cat([torch.ones((N, 1), dtype=torch.bool, device=dev), active], 1)
        cell = ((pts - origin[lay][:, None]) / res).floor().long()
        inside = (cell[..., 0] >= 0) & (cell[..., 0] < Wd) & (cell[..., 1] >= 0) & (cell[..., 1] < H)
        cx, cy = cell[..., 0].clamp(0, Wd - 1), cell[..., 1].clamp(0, H - 1)
        in_wall = deep[lay[:, None].expand_as(cx), cy, cx]
        counts["outside_hallway"] += int((act & (~inside | in_wall)).sum())
        q = bq[fb]                                                                    # torso quats (x,y,z,w)
        up_z = 1.0 - 2.0 * (q[..., 3] ** 2 + q[..., 4] ** 2)
        counts["fallen"] += int((active & (up_z < np.cos(np.radians(45.0)))).sum())
        d_robot = torch.linalg.norm(bq[fb][..., :2] - bq[rb][:, None, :2], dim=-1)
        counts["tunnelled"] += int((active & (d_robot < r_min)).sum())
        if step % args.mem_every == 0 or step == args.steps - 1:
            m = {"step": step, "host_rss_mb": round(rss_mb(), 1)}
            if dev.startswith("cuda"):
                m["device_mem_mb"] = round(torch.cuda.memory_allocated() / 1e6, 1)
                m["device_used_mb"] = round((wp.get_device(dev).total_memory - wp.get_device(dev).free_memory) / 1e6, 1)
            mem.append(m)
    wall = time.perf_counter() - t0
    health = env.health_counters()
    out = {"date": datetime.date.today().isoformat(), "command": "python " + " ".join(sys.argv), "device": dev,
           "num_envs": N, "steps": args.steps, "control_steps": N * args.steps, "density_range": args.density,
           "wall_s": round(wall, 1), "violations": counts, "health": health, "memory": mem}
    out["card"] = machine_info(dev)[0]
    print(json.dumps({k: out[k] for k in ("control_steps", "violations", "health", "wall_s")}))
    if len(mem) >= 3:
        growth = mem[-1]["host_rss_mb"] - mem[1]["host_rss_mb"]
        print(f"host RSS growth after warm-up: {growth:+.1f} MB")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
