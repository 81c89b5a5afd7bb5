"""Tests of train/play.py, run in-process through ``main(argv)`` on CPU (1 world, 6 pedestrian slots, 2 hallways).

What is checked:
1. A 12-step run with a constant-action policy, ``--usd``, ``--depth`` and ``--viewer null`` (Newton's
   ViewerNull) exits 0, prints the summary, writes a compliant USD stage of 13 time codes and a depth
   ``.npz`` (13 frames) + PNG strip.
2. ``--baseline follow`` runs (skipped while warpcrowd/baselines.py does not exist); ``--checkpoint`` with a
   WarpCrowdRunner checkpoint runs (through warpcrowd.evaluation.load_policy), and a corrupt checkpoint
   stops with exit status 2 naming the file.
3. Bad requests stop with exit status 2 and one clear line, before any environment is built: a typo flag
   (with a "did you mean"), a missing checkpoint, an unknown baseline name, no policy, a bad output suffix,
   a world index out of range, a viewer whose package is missing; a bad scene file names the file.
"""

from __future__ import annotations

import importlib.util
import os
import sys

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "train"))
import play  # noqa: E402

SMALL = ["--device", "cpu", "--max_pedestrians", "6", "--num_layouts", "2", "--density", "1.0", "--seed", "3"]


def forward(obs):
    """Constant action: full speed ahead along the robot's heading (normalised actions)."""
    return torch.tensor([[0.6, 0.0, 0.0]]).repeat(obs.batch_size[0], 1)


def _exit_code(argv, policy=None) -> int:
    with pytest.raises(SystemExit) as e:
        play.main(argv, policy=policy)
    return e.value.code


def test_play_records_usd_and_depth_with_null_viewer(tmp_path, capsys):
    from pxr import Usd

    from warpcrowd.recording import check_stage

    usd, npz = tmp_path / "ep.usda", tmp_path / "ep_depth.npz"
    argv = SMALL + ["--steps", "12", "--usd", str(usd), "--depth", str(npz), "--viewer", "null"]
    rc = play.main(argv, policy=forward)
    assert rc == 0
    out = capsys.readouterr().out
    assert "[play] outcome:" in out and "peak contact force" in out and str(usd) in out
    stage = Usd.Stage.Open(str(usd))
    assert stage.GetTimeCodesPerSecond() == 10.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, 12.0)
    assert stage.GetPrimAtPath("/World/Pedestrians/ped00/torso").IsValid()
    assert check_stage(usd) == []
    data = np.load(npz)
    assert data["frames"].shape == (13, 48, 64) and data["frames"].dtype == np.float32
    assert npz.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.skipif(importlib.util.find_spec("warpcrowd.baselines") is None,
                    reason="warpcrowd/baselines.py not written yet")
def test_play_baseline_follow(tmp_path, capsys):
    usd = tmp_path / "follow.usda"
    assert play.main(SMALL + ["--baseline", "follow", "--steps", "5", "--usd", str(usd)]) == 0
    assert usd.exists() and "baseline follow" in capsys.readouterr().out


@pytest.mark.skipif(importlib.util.find_spec("warpcrowd.evaluation") is None,
                    reason="warpcrowd/evaluation.py not written yet")
def test_play_checkpoint_and_a_corrupt_one(tmp_path, capsys):
    from warpcrowd.checkpoint import WarpCrowdRunner
    from warpcrowd.cli import config_from_args
    from warpcrowd.policy import make_runner_cfg
    from warpcrowd.task import WarpCrowdEnv

    cfg = config_from_args(play.parse(SMALL + ["--baseline", "follow"]))
    env = WarpCrowdEnv(cfg)
    ckpt = tmp_path / "model_0.pt"
    WarpCrowdRunner(env, make_runner_cfg(cfg.train), log_dir=None, device=env.device).save(str(ckpt))
    del env
    assert play.main(SMALL + ["--checkpoint", str(ckpt), "--steps", "3"]) == 0
    assert f"checkpoint {ckpt}" in capsys.readouterr().out
    assert play.main(SMALL + ["--checkpoint", str(ckpt), "--steps", "3", "--mirror"]) == 0
    assert f"checkpoint {ckpt} (mirrored)" in capsys.readouterr().out
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint")
    assert _exit_code(SMALL + ["--checkpoint", str(bad), "--steps", "3"]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1 and "corrupt.pt" in lines[0]


def test_typo_flag_exits_2_with_suggestion(capsys):
    assert _exit_code(["--baseline", "follow", "--desnity", "1.0"]) == 2
    err = capsys.readouterr().err
    assert "--desnity" in err and "did you mean '--density'" in err


def test_abbreviated_flag_is_refused(capsys):
    assert _exit_code(["--baseline", "follow", "--dens", "1.0"]) == 2


@pytest.mark.parametrize("argv, policy, message", [
    (["--checkpoint", "/nonexistent/model_1.pt"], None, "no such file"),
    (["--baseline", "folow"], None, "baseline"),
    ([], None, "give a policy"),
    (["--usd", "out.txt"], forward, "must end with .usda"),
    (["--depth", "out.png"], forward, "must end with .npz"),
    (["--world", "1"], forward, "--world 1 is out of range"),
    (["--steps", "0"], forward, "--steps 0 is out of range"),
    (["--baseline", "follow", "--mirror"], None, "--mirror needs --checkpoint"),
])
def test_bad_requests_exit_2(argv, policy, message, capsys):
    assert _exit_code(["--device", "cpu"] + argv, policy) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1 and message in lines[0]


def test_unknown_baseline_suggests_a_name(capsys):
    if importlib.util.find_spec("warpcrowd.baselines") is None:
        pytest.skip("warpcrowd/baselines.py not written yet")
    assert _exit_code(["--baseline", "folow"]) == 2
    assert "did you mean 'follow'" in capsys.readouterr().err


def test_bad_scene_file_names_the_file(tmp_path, capsys):
    bad = tmp_path / "broken_hallway.usda"
    bad.write_text("#usda 1.0\nthis is not usd\n")
    assert _exit_code(SMALL + ["--scene", str(bad)], forward) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1 and "broken_hallway.usda" in lines[0]


@pytest.mark.parametrize("viewer, module", [("viser", "viser"), ("rerun", "rerun"), ("gl", "pyglet")])
def test_missing_viewer_package_says_what_to_install(viewer, module, capsys):
    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed")
    assert _exit_code(["--device", "cpu", "--viewer", viewer], forward) == 2
    assert "pip install" in capsys.readouterr().err


def test_unknown_viewer_is_refused(capsys):
    assert _exit_code(["--viewer", "vizer"], forward) == 2
    assert "invalid choice" in capsys.readouterr().err


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOOK_TIED = os.path.join(ROOT, "checkpoints", "h200_5m_look_tied")
LOOK_TIED_S1 = os.path.join(ROOT, "benchmarks", "results", "eval", "h100_queue", "look_tied_s1_model_50.pt")
PAPER = os.path.join(ROOT, "checkpoints", "h200_5m_paper", "model_49.pt")


@pytest.mark.skipif(not all(map(os.path.exists, (LOOK_TIED, LOOK_TIED_S1, PAPER))),
                    reason="the committed checkpoints are not in this checkout")
def test_a_checkpoint_plays_on_the_robot_it_was_trained_on(capsys):
    """As train/eval.py evaluates it: the camera-tied policy on a robot whose camera follows the motion, the paper
    recipe's without the tie; --set goes on top and the difference from training is named; an ensemble plays."""
    def cfg_of(extra):
        args = play.parse(SMALL + extra)
        play._check_args(args, have_policy=False)
        return play.trial_config(args)

    assert cfg_of(["--checkpoint", LOOK_TIED]).robot.heading_follows_motion is True
    assert cfg_of(["--checkpoint", PAPER]).robot.heading_follows_motion is False
    assert cfg_of(["--baseline", "follow"]).robot.heading_follows_motion is False
    capsys.readouterr()
    untied = cfg_of(["--checkpoint", LOOK_TIED, "--set", "robot.heading_follows_motion=false"])
    assert untied.robot.heading_follows_motion is False
    assert "robot.heading_follows_motion True -> False" in capsys.readouterr().err
    assert play.main(SMALL + ["--checkpoint", LOOK_TIED, LOOK_TIED_S1, "--steps", "3"]) == 0
    assert "ensemble " in capsys.readouterr().out
    assert _exit_code(SMALL + ["--checkpoint", LOOK_TIED, PAPER, "--steps", "3"]) == 2     # two robots: refused
    assert "robot.heading_follows_motion" in capsys.readouterr().err
