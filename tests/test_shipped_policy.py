"""The policy shipped in checkpoints/ loads safely on the CPU, acts, and its exports agree with it."""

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
