"""Does where unused pedestrian slots are parked change the depth render's cost? (BVH-quality check)

Builds the task's worlds, steps them, then times ``DepthSensor.render`` on the same state twice, in
interleaved blocks: (a) parked pedestrians where the reset kernel puts them (50 m below the floor, spread
over 100 m in x), (b) the same bodies moved into a compact grid 3 m under each robot. The images must be
identical (parked bodies are below the floor); only the BVH's shape differs.

    python benchmarks/depth_parking.py --device cpu --num_envs 16 --density 0.5

Measured (2-core CPU VM, 2026-12-13, process time, two runs): 25.7 / 25.9 ms (a) vs 27.9 / 25.8 ms (b):
no speed-up; see NOTES.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    p.add_argument("--device", default=None)
    p.add_argument("--num_envs", type=int, default=16)
    p.add_argument("--density", type=float, default=0.5)
    p.add_argument("--max_pedestrians", type=int, default=48)
    p.add_argument("--renders", type=int, default=15, help="renders per timed block")
    args = p.parse_args(argv)

    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from warpcrowd.config import CrowdConfig, SceneConfig, WarpCrowdConfig
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=args.num_envs, device=args.device, scene=SceneConfig(num_layouts=4),
                          crowd=CrowdConfig(max_pedestrians=args.max_pedestrians, density_ppm2=args.density))
    env = WarpCrowdEnv(cfg)
    for _ in range(3):
        env.step(torch.zeros((env.num_envs, 3), device=env.device))
    w, st = env.world, env.world.state_0
    q_as_parked = st.body_q.numpy().copy()
    active, first, robot = w.ped_active.numpy(), w.ped_first_body.numpy(), w.robot_body.numpy()
    q_compact = q_as_parked.copy()
    for i, j in zip(*np.nonzero(active == 0)):
        spot = q_as_parked[robot[i], :3] + np.array([0.6 * (j % 8), 0.6 * (j // 8), -3.0])
        q_compact[first[i, j]: first[i, j] + 3, :3] = spot

    def block(q):
        st.body_q.assign(q)
        env.depth.render(st)
        wp.synchronize_device(env.device)
        t = time.perf_counter() if env.device.startswith("cuda") else time.process_time()
        for _ in range(args.renders):
            env.depth.render(st)
        wp.synchronize_device(env.device)
        dt = (time.perf_counter() if env.device.startswith("cuda") else time.process_time()) - t
        return dt / args.renders, env.depth.depth_m.numpy().copy()

    ta, tb = [], []
    for _ in range(4):
        a, img_a = block(q_as_parked)
        b, img_b = block(q_compact)
        ta.append(a)
        tb.append(b)
    print(f"{int((active == 0).sum())} parked slots of {active.size}; render per call: as parked "
          f"{1e3 * np.median(ta):.2f} ms, compact {1e3 * np.median(tb):.2f} ms; images identical: "
          f"{np.array_equal(img_a, img_b)}")


if __name__ == "__main__":
    main()
