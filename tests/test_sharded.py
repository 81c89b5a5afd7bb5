"""ShardedEnv (warpcrowd/sharded.py) against the plain environments it is made of: shard k of a sharded run
is a WarpCrowdEnv with the shard's worlds and seed + k, so every tensor must match them exactly."""

import pytest
import torch

from warpcrowd.config import ConfigError, CrowdConfig, SceneConfig, WarpCrowdConfig
from warpcrowd.sharded import ShardedEnv, shard_sizes


def small_cfg(num_envs, seed=0):
    return WarpCrowdConfig(num_envs=num_envs, device="cpu", seed=seed, scene=SceneConfig(num_layouts=3),
                           crowd=CrowdConfig(max_pedestrians=6, density_ppm2=1.0))


def test_shard_sizes():
    assert shard_sizes(10, 3) == [4, 3, 3] and shard_sizes(4, 2) == [2, 2] and shard_sizes(3, 3) == [1, 1, 1]


def test_sharded_steps_equal_the_plain_envs():
    from warpcrowd.task import WarpCrowdEnv

    sharded = ShardedEnv(small_cfg(3), num_workers=2)
    try:
        assert sharded.sizes == [2, 1]
        plain = [WarpCrowdEnv(small_cfg(2, seed=0)), WarpCrowdEnv(small_cfg(1, seed=1))]
        gen = torch.Generator().manual_seed(0)
        first = sharded.get_observations()
        for k in first.keys():
            torch.testing.assert_close(first[k], torch.cat([e.get_observations()[k] for e in plain]), rtol=0, atol=0)
        for _ in range(3):
            a = torch.rand((3, 3), generator=gen) * 2 - 1
            obs, rew, dones, extras = sharded.step(a)
            ref = [plain[0].step(a[:2]), plain[1].step(a[2:])]
            for k in obs.keys():
                torch.testing.assert_close(obs[k], torch.cat([r[0][k] for r in ref]), rtol=0, atol=0)
            torch.testing.assert_close(rew, torch.cat([r[1] for r in ref]), rtol=0, atol=0)
            assert torch.equal(dones, torch.cat([r[2] for r in ref]))
            assert torch.equal(extras["time_outs"], torch.cat([r[3]["time_outs"] for r in ref]))
        assert torch.equal(sharded.episode_length_buf, torch.cat([e.episode_length_buf for e in plain]))
        again = sharded.step(torch.zeros(3, 3))[0]
        assert again["depth"].data_ptr() != obs["depth"].data_ptr()      # fresh tensors each step (rsl-rl)
        with pytest.raises(ValueError, match="shape"):
            sharded.step(torch.zeros(2, 3))
    finally:
        sharded.close()


def test_bad_worker_counts_are_refused():
    with pytest.raises(ConfigError, match="cpu_workers=3 is out of range"):
        ShardedEnv(small_cfg(2), num_workers=3)
    cfg = small_cfg(2)
    cfg.device = "cuda"
    with pytest.raises(ConfigError, match="needs device='cpu'"):
        ShardedEnv(cfg, num_workers=2)
