"""CPU inference latency of the warpcrowd actor for ONE observation (the on-robot case), three runtimes.

Runtimes: torch eager (the ``AuxCNNModel`` called with a batch-1 TensorDict under ``inference_mode``, as
``runner.get_inference_policy()`` is used), TorchScript (``policy.pt`` from ``export_policy``, called with
the pre-split ``(obs_1d, [depth])`` tensors) and ONNX Runtime (``policy.onnx``, CPU provider, numpy feeds).
Each runs with 1 thread and with all logical CPUs; after ``--warmup`` calls, ``--calls`` calls are timed
one by one (``perf_counter_ns``) and the median, p99 and mean are reported. The weights are untrained
(latency does not depend on them); the observation shapes are WarpCrowdConfig's defaults unless given.
``--ensemble K`` times the mean of K actors instead (``warpcrowd.ensemble``: ``averaged`` in eager mode, one
``EnsembleActor`` file for TorchScript and ONNX, as ``train/export.py --checkpoint A B C`` ships it).

Success looks like: a table of 6 rows, all well under the 100 ms control period (10 Hz), and the parameter
count of the exported actor (the aux head is trained but not exported).

    python benchmarks/policy_latency.py --json benchmarks/results/policy_latency_cpu.json
    python benchmarks/policy_latency.py --ensemble 3 --json benchmarks/results/policy_latency_ensemble3_cpu.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import tempfile
import time

import numpy as np
import torch
from tensordict import TensorDict

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpcrowd.config import WarpCrowdConfig  # noqa: E402
from warpcrowd.ensemble import EnsembleActor, averaged  # noqa: E402
from warpcrowd.policy import (actor_io, aux_parameters, build_actor, export_policy, make_runner_cfg,  # noqa: E402
                              onnx_session, split_actor_obs)


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def versions() -> dict:
    import onnx
    import onnxruntime
    import tensordict
    from importlib.metadata import version

    return {"python": platform.python_version(), "torch": torch.__version__, "onnxruntime": onnxruntime.__version__,
            "onnx": onnx.__version__, "rsl_rl_lib": version("rsl-rl-lib"), "tensordict": tensordict.__version__,
            "numpy": np.__version__}


def one_observation(args) -> TensorDict:
    cfg = WarpCrowdConfig(num_envs=1, device="cpu")
    k = args.history or cfg.camera.history
    h = args.height or cfg.camera.height_px
    w = args.width or cfg.camera.width_px
    g = torch.Generator().manual_seed(0)
    return TensorDict({
        "depth": torch.rand(1, k, h, w, generator=g),
        "state": torch.randn(1, 9, generator=g),
        "waypoints": torch.randn(1, 2 * cfg.task.num_waypoints, generator=g),
        "contact": torch.rand(1, 6, generator=g),
        "privileged": torch.randn(1, args.privileged_dim, generator=g),
        "aux_targets": torch.rand(1, 3, generator=g),
    }, batch_size=[1])


def time_calls(fn, warmup: int, calls: int) -> dict:
    for _ in range(warmup):
        fn()
    ts = np.empty(calls, dtype=np.int64)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        fn()
        ts[i] = time.perf_counter_ns() - t0
    us = ts / 1e3
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean()),
            "min_us": float(us.min()), "calls": calls, "warmup": warmup}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--height", type=int, default=None)
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--history", type=int, default=None)
    ap.add_argument("--privileged-dim", type=int, default=36)
    ap.add_argument("--ensemble", type=int, default=1, help="time the mean of this many actors (1 to 16)")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    if not 1 <= args.ensemble <= 16:
        ap.error(f"--ensemble={args.ensemble} is out of range; allowed 1 to 16")

    torch.manual_seed(0)
    obs = one_observation(args)
    train_cfg = WarpCrowdConfig().train
    members = [build_actor(obs, make_runner_cfg(train_cfg)).eval() for _ in range(args.ensemble)]
    actor = members[0]
    n_total = sum(p.numel() for m in members for p in m.parameters())
    n_aux = sum(p.numel() for m in members for p in aux_parameters(m))
    n_std = sum(p.numel() for m in members for p in m.distribution.parameters())
    n_export = n_total - n_aux - n_std
    print(f"actor parameters ({args.ensemble} actor{'s' if args.ensemble > 1 else ''}): {n_total:,} in training "
          f"({n_aux:,} aux head, {n_std} log-std); {n_export:,} exported")
    eager = averaged(members)
    exported = EnsembleActor(members) if args.ensemble > 1 else actor

    all_threads = os.cpu_count() or 1
    thread_counts = sorted({1, all_threads})
    results = []
    with tempfile.TemporaryDirectory() as d:
        paths = export_policy(exported, d)
        jit = torch.jit.load(paths["jit"], map_location="cpu").eval()
        obs_1d, obs_2d = split_actor_obs(actor_io(actor), obs)
        feed = {"obs": obs_1d.numpy()}
        feed.update({g: x.numpy() for g, x in zip(actor.obs_groups_2d, obs_2d)})
        with torch.inference_mode():
            ref = eager(obs).numpy()
        try:
            from tqdm import tqdm
        except ImportError:  # tqdm is a project dependency; keep the benchmark usable without it
            def tqdm(x, **_):
                return x
        runs = [(rt, t) for t in thread_counts for rt in ("torch_eager", "torchscript", "onnxruntime")]
        for runtime, threads in tqdm(runs, desc="latency", unit="config"):
            torch.set_num_threads(threads)
            if runtime == "torch_eager":
                def fn():
                    with torch.inference_mode():
                        return eager(obs)
            elif runtime == "torchscript":
                def fn():
                    with torch.inference_mode():
                        return jit(obs_1d, obs_2d)
            else:
                sess = onnx_session(paths["onnx"], num_threads=threads)
                def fn():
                    return sess.run(["actions"], feed)[0]
            out = fn()
            out = out.numpy() if isinstance(out, torch.Tensor) else out
            err = float(np.abs(out - ref).max())
            r = {"runtime": runtime, "threads": threads, **time_calls(fn, args.warmup, args.calls),
                 "max_abs_diff_vs_eager": err}
            results.append(r)

    print(f"\n{'runtime':<13} {'threads':>7} {'median us':>10} {'p99 us':>10} {'mean us':>10} {'max|d|':>9}")
    for r in results:
        print(f"{r['runtime']:<13} {r['threads']:>7} {r['median_us']:>10.1f} {r['p99_us']:>10.1f} "
              f"{r['mean_us']:>10.1f} {r['max_abs_diff_vs_eager']:>9.1e}")

    report = {
        "benchmark": "policy_latency",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": " ".join(["python"] + [os.path.relpath(sys.argv[0])] + sys.argv[1:]) if argv is None else
                   " ".join(["python", "benchmarks/policy_latency.py", *argv]),
        "cpu_model": cpu_model(),
        "logical_cpus": all_threads,
        "platform": platform.platform(),
        "versions": versions(),
        "observation_shapes": {k: list(v.shape) for k, v in obs.items()},
        "actor_groups": list(actor.obs_groups_2d) + list(actor.obs_groups),
        "parameters": {"actor_training": n_total, "aux_head": n_aux, "log_std": n_std, "exported": n_export},
        "batch_size": 1,
        "ensemble_size": args.ensemble,
        "results": results,
        "notes": "untrained weights; TorchScript/ONNX get pre-split tensors, eager gets the TensorDict",
    }
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        tmp = args.json + ".tmp"
        with open(tmp, "w") as f:
            json.dump(report, f, indent=2)
            f.write("\n")
        os.replace(tmp, args.json)
        print(f"wrote {args.json}")
    return report


if __name__ == "__main__":
    main()
