"""The policy shipped in checkpoints/ loads safely on the CPU, acts, its exports agree with it, and its CPU
evaluation reproduces the committed table (first wave of trials)."""

import os

import numpy as np
import torch

from warpcrowd.config import CrowdConfig, SceneConfig, WarpCrowdConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(ROOT, "checkpoints", "h200_5m_paper")


def test_shipped_checkpoint_loads_weights_only_and_runs_on_cpu():
    from warpcrowd.checkpoint import load_checkpoint
    from warpcrowd.evaluation import load_policy
    from warpcrowd.policy import onnx_actions
    from warpcrowd.task import WarpCrowdEnv

    ck = os.path.join(SHIPPED, "model_49.pt")
    state = load_checkpoint(ck)                        # weights_only=True; trained on CUDA, mapped to CPU
    assert state["iter"] == 49
    env = WarpCrowdEnv(WarpCrowdConfig(num_envs=2, device="cpu", scene=SceneConfig(num_layouts=2),
                                       crowd=CrowdConfig(max_pedestrians=6)))
    policy = load_policy(ck, env)
    obs = env.get_observations()
    for _ in range(3):
        a = policy(obs)
        assert a.shape == (2, 3) and torch.isfinite(a).all()
        obs, _, _, _ = env.step(a)
    one = obs[0:1]
    onnx = onnx_actions(os.path.join(SHIPPED, "policy.onnx"), one)
    np.testing.assert_allclose(onnx, policy(one).numpy(), atol=1e-4)
    jit = load_policy(os.path.join(SHIPPED, "policy.pt"), env)
    np.testing.assert_allclose(jit(one).numpy(), policy(one).numpy(), atol=1e-4)


def test_cpu_evaluation_reproduces_the_committed_table(tmp_path):
    """The first wave (45 trials at --num_envs 45) of the committed 360-trial evaluation, re-run on the CPU."""
    import json
    import subprocess
    import sys

    root = ROOT
    out = tmp_path / "e45.json"
    subprocess.run([sys.executable, "train/eval.py", "--checkpoint", os.path.join(SHIPPED, "model_49.pt"), "--trials", "45", "--num_envs", "45",
                    "--device", "cpu", "--no_progress", "--out", str(out)], cwd=root, check=True,
                   capture_output=True, timeout=1800)
    ours = json.loads(out.read_text())["trials"]
    with open(os.path.join(root, "benchmarks/results/eval/policy_h200_5m_cpu360.json")) as f:
        committed = json.load(f)["trials"][:45]
    assert [t["trial"] for t in ours] == [t["trial"] for t in committed]
    for a, b in zip(ours, committed):
        for k in ("layout", "episode", "rng_key", "num_pedestrians", "success", "reached_goal", "violation",
                  "timeout", "contacts"):
            assert a[k] == b[k], (a["trial"], k, a[k], b[k])
        for k in ("time_to_goal_s", "peak_force_N", "impulse_Ns", "path_length_m"):
            if b[k] is None:
                assert a[k] is None, (a["trial"], k)
            else:
                assert abs(a[k] - b[k]) <= 1e-3 * max(1.0, abs(b[k])), (a["trial"], k, a[k], b[k])
