"""Broad phase by measurement, and the contact buffer against the real contact count.

Builds the task's worlds at a density, steps them with random actions, and on the same states times
``CollisionPipeline.collide`` with each broad phase Newton offers for this model ('sap', 'nxn'); records
the rigid contact count per collide (max and mean) against the buffer the world allocates
(``rigid_contact_max``), so the buffer can be sized from data.

    python benchmarks/broad_phase.py --device cpu --num_envs 16 --density 1.6 --json benchmarks/results/broad_phase_cpu.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    p.add_argument("--device", default=None)
    p.add_argument("--num_envs", type=int, default=16)
    p.add_argument("--density", type=float, default=1.6)
    p.add_argument("--max_pedestrians", type=int, default=48)
    p.add_argument("--steps", type=int, default=20, help="control steps; collide is timed on each step's state")
    p.add_argument("--reps", type=int, default=3, help="timed collides per state and broad phase")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    import newton
    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from benchmarks.throughput import versions, write_json
    from warpcrowd.config import CrowdConfig, SceneConfig, WarpCrowdConfig
    from warpcrowd.device import machine_info
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=args.num_envs, device=args.device, scene=SceneConfig(num_layouts=16),
                          crowd=CrowdConfig(max_pedestrians=args.max_pedestrians, density_ppm2=args.density))
    env = WarpCrowdEnv(cfg)
    w, dev = env.world, env.device
    buffer = w.pipe.rigid_contact_max if hasattr(w.pipe, "rigid_contact_max") else None
    pipes = {}
    for bp in ("sap", "nxn"):
        pipe = newton.CollisionPipeline(w.model, broad_phase=bp, rigid_contact_max=buffer)
        pipes[bp] = (pipe, pipe.contacts())
    times = {bp: [] for bp in pipes}
    counts = {bp: [] for bp in pipes}
    g = torch.Generator(device=dev).manual_seed(0)
    for _ in range(args.steps):
        env.step(torch.rand((env.num_envs, 3), device=dev, generator=g) * 2 - 1)
        for bp, (pipe, contacts) in pipes.items():
            pipe.collide(w.state_0, contacts)                 # warm-up / compile on the first state
            wp.synchronize_device(dev)
            t = time.perf_counter()
            for _ in range(args.reps):
                pipe.collide(w.state_0, contacts)
            wp.synchronize_device(dev)
            times[bp].append((time.perf_counter() - t) / args.reps)
            counts[bp].append(int(contacts.rigid_contact_count.numpy()[0]))
    card, driver = machine_info(str(dev))
    out = {"card": card, "driver": driver, "date": datetime.date.today().isoformat(),
           "command": "python " + " ".join([os.path.relpath(sys.argv[0])] + sys.argv[1:]), "versions": versions(),
           "num_envs": env.num_envs, "density": args.density, "max_pedestrians": args.max_pedestrians,
           "rigid_contact_max": buffer, "results": {}}
    for bp in pipes:
        out["results"][bp] = {"collide_ms_median": 1e3 * float(np.median(times[bp])),
                              "contacts_max": max(counts[bp]), "contacts_mean": float(np.mean(counts[bp]))}
    same = counts["sap"] == counts["nxn"]
    out["same_contact_counts"] = same
    print(json.dumps(out["results"]), "buffer", buffer, "same counts:", same)
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
