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
        assert sharded.health_counters()["physics_blowups"] == 0
        sharded._procs[1].kill()                                         # a worker dies: a clear error
        sharded._procs[1].join()
        with pytest.raises(RuntimeError, match="worker process stopped"):
            sharded.step(torch.zeros(3, 3))
    finally:
        sharded.close()


def test_bad_worker_counts_are_refused():
    with pytest.raises(ConfigError, match="cpu_workers=3 is out of range"):
        ShardedEnv(small_cfg(2), num_workers=3)
    cfg = small_cfg(2)
    cfg.device = "cuda"
    with pytest.raises(ConfigError, match="needs device='cpu'"):
        ShardedEnv(cfg, num_workers=2)


def test_run_py_trains_with_two_cpu_workers(tmp_path, capsys):
    import os
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "train"))
    from run import main

    from warpcrowd.checkpoint import load_checkpoint

    args = ["--num_envs", "2", "--device", "cpu", "--max_pedestrians", "4", "--num_layouts", "3",
            "--num_steps_per_env", "4", "--no_export", "--max_iterations", "1", "--cpu_workers", "2",
            "--log_dir", str(tmp_path)]
    assert main(args) == 0
    assert "2 worlds in 2 CPU processes [1, 1]" in capsys.readouterr().out
    saved = load_checkpoint(tmp_path / "model_0.pt")
    assert saved["infos"]["obs_shapes"]["depth"]["shape"][0] == 4
    with pytest.raises(ConfigError, match="cpu_workers=0 is out of range"):
        main(args[:-4] + ["--cpu_workers", "0", "--log_dir", str(tmp_path / "b")])
