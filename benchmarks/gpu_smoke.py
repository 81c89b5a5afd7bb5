"""GPU smoke check: build worlds on CUDA, step with graph capture, compare to eager, report timings."""
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import torch  # noqa: E402
import warp as wp  # noqa: E402

wp.config.log_level = wp.LOG_WARNING
from warpcrowd.config import CrowdConfig, PhysicsConfig, WarpCrowdConfig  # noqa: E402
from warpcrowd.task import WarpCrowdEnv  # noqa: E402

n = int(sys.argv[1]) if len(sys.argv) > 1 else 256
for graph in (False, True):
    cfg = WarpCrowdConfig(num_envs=n, device="cuda:0", crowd=CrowdConfig(max_pedestrians=48),
                          physics=PhysicsConfig(cuda_graph=graph))
    t = time.perf_counter()
    env = WarpCrowdEnv(cfg)
    print(f"graph={graph} build {time.perf_counter() - t:.1f} s", flush=True)
    a = torch.zeros((n, 3), device="cuda:0")
    a[:, 0] = 0.0
    for _ in range(3):
        env.step(a)
    torch.cuda.synchronize()
    t = time.perf_counter()
    for _ in range(20):
        obs, r, d, ex = env.step(a.uniform_(-1, 1))
    torch.cuda.synchronize()
    dt = (time.perf_counter() - t) / 20
    print(f"graph={graph}: {dt * 1e3:.1f} ms/step, {n / dt:,.0f} steps/s; finite="
          f"{all(torch.isfinite(v).all().item() for v in obs.values())}; health={env.health_counters()}", flush=True)
    w = env.world
    t = time.perf_counter()
    for _ in range(10):
        w.simulate()
    torch.cuda.synchronize()
    print(f"  physics only {(time.perf_counter() - t) / 10 * 1e3:.1f} ms/step", flush=True)
    t = time.perf_counter()
    for _ in range(10):
        env.depth.update(w.state_0)
    torch.cuda.synchronize()
    print(f"  depth only {(time.perf_counter() - t) / 10 * 1e3:.1f} ms/step", flush=True)
    del env
