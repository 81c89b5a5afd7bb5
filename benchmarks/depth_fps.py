"""Depth frames per second of the robot camera (64 x 48 by default) over batched worlds.

Builds a plain hallway per world directly with ``newton.ModelBuilder`` (two long walls, a few pillars, a
robot cylinder, ``--peds`` pedestrians of three capsules each (torso + two legs, each on its own body)
scattered in front of the robot, a global ground plane), replicates it ``--num_worlds`` times, and times
``DepthSensor.render`` (camera poses + BVH update + ray casting + range gates) and ``DepthSensor.update``
(render + noise + history push), for each backend (SensorCamera, intersect_ray), BVH update (rebuild,
refit) and scenario (bodies as built; pedestrians permuted within each world, i.e. far from where the tree
was built, as late in an episode). A frame is one camera image of one world.

    python benchmarks/depth_fps.py --num_worlds 16 --peds 30 --device cpu --json benchmarks/results/depth_fps_cpu.json

Success looks like: a line per backend with frames/s, and the JSON file (date, command, CPU/GPU) written.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

wp.config.enable_backward = False
wp.config.log_level = wp.LOG_WARNING

import newton  # noqa: E402

from warpcrowd.config import CameraConfig  # noqa: E402
from warpcrowd.sensors import DepthSensor, update_shape_bvh  # noqa: E402


def build_scene(num_worlds: int, peds: int, device, seed: int = 0):
    rng = np.random.default_rng(seed)
    env = newton.ModelBuilder()
    I = wp.quat_identity()
    robot = env.add_body(xform=wp.transform((0.0, 0.0, 0.25), I), label="robot")
    env.add_shape_cylinder(robot, radius=0.30, half_height=0.25)
    for y in (-2.0, 2.0):                                         # hallway 4 m wide, 24 m long
        env.add_shape_box(-1, xform=wp.transform((8.0, y + math.copysign(0.1, y), 1.25), I), hx=12.0, hy=0.1, hz=1.25)
    for x in (4.0, 9.0, 14.0):                                    # pillars
        env.add_shape_box(-1, xform=wp.transform((x, 1.5, 1.25), I), hx=0.2, hy=0.2, hz=1.25)
    for _ in range(peds):                                         # torso + two legs, hips at 0.9 m
        px, py = rng.uniform(0.8, 12.0), rng.uniform(-1.6, 1.6)
        torso = env.add_body(xform=wp.transform((px, py, 1.35), I))
        env.add_shape_capsule(torso, radius=0.17, half_height=0.28)
        for side in (-1.0, 1.0):
            leg = env.add_body(xform=wp.transform((px, py + 0.1 * side, 0.45), I))
            env.add_shape_capsule(leg, radius=0.07, half_height=0.38)
    b = newton.ModelBuilder()
    b.replicate(env, copy_count=num_worlds)
    b.add_ground_plane()
    model = b.finalize(device=device)
    robot_body = wp.array(model.body_world_start.numpy()[:num_worlds] + robot, dtype=wp.int32, device=device)
    return model, model.state(), robot_body


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} logical cores)"
    except OSError:
        pass
    return f"{platform.processor() or platform.machine()} ({os.cpu_count()} logical cores)"


def time_call(fn, iters: int, device, repeats: int = 1) -> tuple[float, float, float]:
    """Seconds per call over ``repeats`` blocks of ``iters`` calls: (median wall, min wall, median process CPU).

    On a shared CPU host the process CPU time is less affected by other processes (Warp's CPU kernels run on one
    thread), though a VM host's steal time still inflates it;
    on a GPU only the wall time means anything."""
    fn()                                                          # warm-up (compiles / loads kernels)
    wp.synchronize_device(device)
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(iters):
            fn()
        wp.synchronize_device(device)
        walls.append((time.perf_counter() - t0) / iters)
        cpus.append((time.process_time() - c0) / iters)
    return float(np.median(walls)), float(np.min(walls)), float(np.median(cpus))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--num_worlds", type=int, default=16)
    ap.add_argument("--peds", type=int, default=30)
    ap.add_argument("--device", default=None, help="cpu, cuda, cuda:N (default: cuda:0 if available)")
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--height", type=int, default=48)
    ap.add_argument("--extra_cameras", nargs="*", default=[])
    ap.add_argument("--backend", nargs="+", default=["sensor_camera", "intersect_ray"],
                    choices=["sensor_camera", "intersect_ray"])
    ap.add_argument("--bvh_update", nargs="+", default=["rebuild", "refit"], choices=["rebuild", "refit"])
    ap.add_argument("--scenario", nargs="+", default=["as_built", "moved"], choices=["as_built", "moved"],
                    help="as_built: bodies where finalize built the BVH; moved: pedestrian bodies permuted within "
                         "each world (same scene statistics, far from the build-time layout, as late in an episode)")
    ap.add_argument("--iters", type=int, default=0, help="timed calls per block (default: about 0.5 s worth)")
    ap.add_argument("--repeats", type=int, default=5, help="timed blocks; the median block is reported")
    ap.add_argument("--json", default=None, help="write the results to this file")
    args = ap.parse_args(argv)

    device = args.device or ("cuda:0" if wp.is_cuda_available() else "cpu")
    model, state, robot_body = build_scene(args.num_worlds, args.peds, device)
    cfg = CameraConfig(width_px=args.width, height_px=args.height, extra_cameras=list(args.extra_cameras))
    results = []
    q_built = state.body_q.numpy().copy()
    q_moved = q_built.copy()
    rng = np.random.default_rng(1)
    rb = robot_body.numpy()
    bodies_per_world = model.body_count // args.num_worlds
    for w in range(args.num_worlds):
        idx = np.array([i for i in range(w * bodies_per_world, (w + 1) * bodies_per_world) if i != rb[w]])
        if idx.size:
            q_moved[idx, :3] = q_built[rng.permutation(idx), :3]
    runs = [(sc, be, bv) for sc in args.scenario for be in args.backend for bv in args.bvh_update]
    for scenario, backend, bvh_update in runs:
        # every run starts from a tree built for the as-built layout (what finalize left), then the scenario
        state.body_q.assign(q_built)
        update_shape_bvh(model, state, "rebuild")
        state.body_q.assign(q_moved if scenario == "moved" else q_built)
        sensor = DepthSensor(model, cfg, robot_body, seed=0, device=device, backend=backend, bvh_update=bvh_update)
        frames = sensor.num_views
        iters = args.iters
        if iters <= 0:
            dt = time_call(lambda: sensor.render(state), 3, device)[0]
            iters = max(5, int(0.5 / max(dt, 1e-6)))
        t_render, t_render_min, c_render = time_call(lambda: sensor.render(state), iters, device, args.repeats)
        t_update, t_update_min, c_update = time_call(lambda: sensor.update(state), iters, device, args.repeats)
        valid = float(np.mean(sensor.depth_m.numpy() > 0))
        r = {"scenario": scenario, "backend": backend, "bvh_update": bvh_update, "iters": iters,
             "repeats": args.repeats, "frames_per_call": frames,
             "render_ms": 1e3 * t_render, "update_ms": 1e3 * t_update,
             "render_fps": frames / t_render, "update_fps": frames / t_update,
             "render_fps_best": frames / t_render_min, "update_fps_best": frames / t_update_min,
             "render_fps_per_cpu_second": frames / c_render, "update_fps_per_cpu_second": frames / c_update,
             "valid_pixel_fraction": valid}
        results.append(r)
        print(f"{scenario:8s} {backend:13s} {bvh_update:7s} {args.num_worlds} worlds x {args.peds} peds x "
              f"{sensor.num_cams} cam(s) {args.width}x{args.height}: render {r['render_ms']:.2f} ms = {r['render_fps']:,.0f} frames/s "
              f"(best {r['render_fps_best']:,.0f}, per CPU s {r['render_fps_per_cpu_second']:,.0f}), "
              f"update {r['update_ms']:.2f} ms = {r['update_fps']:,.0f} frames/s "
              f"(per CPU s {r['update_fps_per_cpu_second']:,.0f}), valid px {valid:.2f}")

    if args.json:
        dev = wp.get_device(device)
        out = {
            "benchmark": "depth_fps",
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "command": "python " + " ".join([os.path.relpath(__file__)] + (argv if argv is not None else sys.argv[1:])),
            "device": str(dev),
            "device_name": dev.name if dev.is_cuda else cpu_name(),
            "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
            "note": "render = camera poses + shape BVH update + ray casting + range gates; update = render + noise "
                    "+ history push; fps = frames / median wall time of a block; fps_per_cpu_second = frames / "
                    "process CPU time (less affected by other processes, though a VM host's steal time still "
                    "inflates it); a frame = one image of one world",
            "warp": wp.config.version,
            "newton": newton.__version__,
            "num_worlds": args.num_worlds,
            "peds_per_world": args.peds,
            "capsules_per_ped": 3,
            "shapes_per_world": int(model.shape_count - 1) // args.num_worlds,
            "resolution": [args.width, args.height],
            "cameras": list(sensor.rig.names),
            "results": results,
        }
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
            f.write("\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
