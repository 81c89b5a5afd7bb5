"""The policy ensemble (warpcrowd.ensemble): ``train/eval.py --checkpoint A B`` and its one-file export (CPU).

Checked against something independent of the ensemble's code: an ensemble of one policy twice must drive every
trial exactly as that policy alone (the mean of two equal float32 actions is exact), two trained policies'
ensemble must act as the mean of their separately computed actions, and the TorchScript and ONNX exports must
give those actions. Members trained on another robot are refused, naming the setting."""

from __future__ import annotations

import importlib.util
import json
import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import warp as wp

wp.config.log_level = wp.LOG_WARNING

from warpcrowd.config import ConfigError, CrowdConfig, SceneConfig, WarpCrowdConfig  # noqa: E402
from warpcrowd import trained as trained_mod  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIED = os.path.join(ROOT, "checkpoints", "h200_5m_look_tied", "model_50.pt")
TIED_S1 = os.path.join(ROOT, "benchmarks", "results", "eval", "h100_queue", "look_tied_s1_model_50.pt")
PAPER = os.path.join(ROOT, "checkpoints", "h200_5m_paper", "model_49.pt")
SMALL = ["--device", "cpu", "--num_envs", "4", "--max_pedestrians", "8", "--num_layouts", "4", "--no_progress",
         "--trials", "4", "--episode_length_s", "2"]

pytestmark = pytest.mark.skipif(not all(map(os.path.isfile, (TIED, TIED_S1, PAPER))),
                                reason="the committed checkpoints are not in this checkout")


def _script(name):
    spec = importlib.util.spec_from_file_location(f"_wc_{name}_ens", os.path.join(ROOT, "train", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _env_and_obs():
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=2, device="cpu", seed=1, scene=SceneConfig(num_layouts=2),
                          crowd=CrowdConfig(max_pedestrians=8, density_ppm2=1.0))
    cfg.robot.heading_follows_motion = True               # the members' robot
    env = WarpCrowdEnv(cfg)
    for _ in range(3):
        obs, _, _, _ = env.step(torch.tensor([[0.5, 0.1, -0.2], [0.0, -0.3, 0.4]]))
    return env, obs


def test_an_ensemble_of_one_policy_twice_drives_every_trial_as_that_policy(tmp_path):
    evaluate = _script("eval")
    one, two = str(tmp_path / "one.json"), str(tmp_path / "two.json")
    assert evaluate.main(["--checkpoint", TIED, *SMALL, "--out", one]) == 0
    assert evaluate.main(["--checkpoint", TIED, TIED, *SMALL, "--out", two]) == 0
    a, b = json.load(open(one)), json.load(open(two))
    assert a["trials"] == b["trials"] and a["summary"] == b["summary"]
    assert a["meta"]["method"] == "checkpoint:model_50.pt"
    assert b["meta"]["method"] == "ensemble:h200_5m_look_tied/model_50.pt+h200_5m_look_tied/model_50.pt"
    assert b["meta"]["checkpoint"] == [TIED, TIED] and b["meta"]["checkpoint_sha256"] == [a["meta"]["checkpoint_sha256"]] * 2


@pytest.mark.filterwarnings("ignore::DeprecationWarning")   # torch.jit.script / save in torch 2.13
def test_the_ensemble_acts_as_the_mean_of_its_members_and_exports_as_one_file(tmp_path):
    from warpcrowd.ensemble import EnsembleActor, averaged
    from warpcrowd.evaluation import load_policy
    from warpcrowd.policy import onnx_actions

    env, obs = _env_and_obs()
    pa, pb = load_policy(TIED, env), load_policy(TIED_S1, env)
    a, b = pa(obs), pb(obs)
    assert float((a - b).abs().max()) > 1e-2                   # two training seeds: different actions
    want = (a + b) / 2
    torch.testing.assert_close(averaged([pa, pb])(obs), want, atol=1e-6, rtol=0)
    out = tmp_path / "ens"
    assert _script("export").main(["--checkpoint", TIED, TIED_S1, "--out", str(out)]) == 0    # train/export.py
    paths = {"jit": str(out / "policy.pt"), "onnx": str(out / "policy.onnx"), "io": str(out / "policy_io.json")}
    io = json.load(open(paths["io"]))
    assert io["ensemble_size"] == 2 and io["warpcrowd_cfg"]["robot"]["heading_follows_motion"] is True
    np.testing.assert_allclose(load_policy(paths["jit"], env)(obs).numpy(), want.numpy(), atol=1e-5, rtol=0)
    np.testing.assert_allclose(onnx_actions(paths["onnx"], obs), want.numpy(), atol=1e-4, rtol=0)
    # --mirror on an ensemble: the mirror image of the mean (for left-hand traffic), as one file
    from warpcrowd.mirror import mirrored

    left = tmp_path / "ens_left"
    assert _script("export").main(["--checkpoint", TIED, TIED_S1, "--mirror", "--out", str(left)]) == 0
    io_left = json.load(open(left / "policy_io.json"))
    assert io_left["mirrored"] is True and io_left["ensemble_size"] == 2
    want_left = mirrored(averaged([pa, pb]))(obs)
    assert float((want_left - want).abs().max()) > 1e-2
    np.testing.assert_allclose(load_policy(str(left / "policy.pt"), env)(obs).numpy(), want_left.numpy(), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="member 1 reads obs_groups"):
        io = dict(obs_dim=3, obs_groups_2d=[], obs_channels_2d=[], obs_dims_2d=[])
        EnsembleActor([SimpleNamespace(obs_groups=["state"], **io), SimpleNamespace(obs_groups=["contact"], **io)])
    with pytest.raises(ValueError, match="at least one policy"):
        averaged([])


def test_members_trained_on_another_robot_are_refused_naming_the_setting():
    evaluate = _script("eval")
    assert trained_mod.ensemble_cfg([TIED, TIED_S1]).robot.heading_follows_motion is True    # same robot: accepted
    with pytest.raises(ConfigError, match=r"member .*model_49.pt.* robot.heading_follows_motion False -> True"):
        evaluate.main(["--checkpoint", TIED, PAPER, *SMALL])
