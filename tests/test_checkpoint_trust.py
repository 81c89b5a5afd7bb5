"""Nothing a checkpoint holds runs or slips through: its config names only the project's classes, its weights are
finite tensors, its fields have the types they must have, an export fits the env it is run in, and the CLIs
refuse bad flags (export.py, eval.py) at start, with one clear line and status 2.

Bad checkpoints are copies of the shipped ``h200_5m_look_tied/model_50.pt`` with one thing changed.
"""

from __future__ import annotations

import builtins
import copy
import os
import sys

import numpy as np
import pytest
import torch
import warp as wp

from warpcrowd.checkpoint import CheckpointError, WarpCrowdRunner, check_state_dict, load_checkpoint
from warpcrowd.config import CrowdConfig, SceneConfig, WarpCrowdConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED_DIR = os.path.join(ROOT, "checkpoints", "h200_5m_look_tied")
SHIPPED = os.path.join(SHIPPED_DIR, "model_50.pt")
SHIPPED_JIT = os.path.join(SHIPPED_DIR, "policy.pt")
EVAL_FAST = ["--trials", "1", "--num_envs", "1", "--device", "cpu", "--max_pedestrians", "4", "--num_layouts", "2",
             "--episode_length_s", "1", "--no_progress"]


@pytest.fixture(scope="module")
def shipped_state():
    return load_checkpoint(SHIPPED, map_location="cpu")


@pytest.fixture(scope="module")
def env():
    from warpcrowd.task import WarpCrowdEnv

    return WarpCrowdEnv(WarpCrowdConfig(num_envs=1, device="cpu", scene=SceneConfig(num_layouts=2),
                                        crowd=CrowdConfig(max_pedestrians=4)))


def _variant(tmp_path, state, name, edit) -> str:
    s = copy.deepcopy(state)
    edit(s)
    path = tmp_path / name
    torch.save(s, path)
    return str(path)


def _runner(env, state):
    from warpcrowd.policy import make_runner_cfg

    cfg = WarpCrowdConfig.from_dict(state["infos"]["warpcrowd_cfg"])
    return WarpCrowdRunner(env, make_runner_cfg(cfg.train), log_dir=None, device="cpu")


def _exit_2(main, argv, capsys) -> str:
    from warpcrowd.cli import run_main

    with pytest.raises(SystemExit) as e:
        run_main(lambda: main(argv))
    out, err = capsys.readouterr()
    assert e.value.code == 2, err
    assert "trials in" not in out and "exported" not in out, out        # refused before any work
    return err


# ------------------------------------------------------------------------------ 1. class names


@pytest.mark.parametrize("field,value", [("class_name", "this:s"), ("class_name", "builtins:print"),
                                         ("class_name", "os:system"), ("distribution", "builtins:print")])
def test_a_config_naming_a_foreign_callable_is_refused_before_anything_is_imported(tmp_path, shipped_state, env,
                                                                                 monkeypatch, field, value):
    """``infos.runner_cfg.actor.class_name`` (and the distribution's) may name the project's classes only: any
    other callable (the Zen of Python, print, os.system) is refused by name, never imported, never called."""
    from warpcrowd.evaluation import load_policy

    def edit(s):
        actor = s["infos"]["runner_cfg"]["actor"]
        if field == "class_name":
            actor["class_name"] = value
        else:
            actor["distribution_cfg"]["class_name"] = value

    path = _variant(tmp_path, shipped_state, "evil_cfg.pt", edit)
    calls = []
    monkeypatch.setattr(builtins, "print", lambda *a, **k: calls.append(a))
    monkeypatch.delitem(sys.modules, "this", raising=False)
    with pytest.raises(CheckpointError) as e:
        load_policy(path, env)
    monkeypatch.undo()
    msg = str(e.value)
    what = "actor.class_name" if field == "class_name" else "actor.distribution_cfg.class_name"
    assert what in msg and value in msg and "evil_cfg.pt" in msg, msg
    assert ("warpcrowd.policy:AuxCNNModel" if field == "class_name" else "GaussianDistribution") in msg
    assert calls == [] and "this" not in sys.modules


def test_every_shipped_checkpoint_uses_an_allowed_class():
    import glob

    from warpcrowd.policy import ACTOR_CLASSES, DISTRIBUTION_CLASSES

    paths = glob.glob(os.path.join(ROOT, "checkpoints", "*", "model_*.pt"))
    assert SHIPPED in paths                                    # (a sparse checkout may hold only this one)
    for p in paths:
        actor = load_checkpoint(p, required_keys=("actor_state_dict",))["infos"]["runner_cfg"]["actor"]
        assert actor["class_name"] in ACTOR_CLASSES and actor["distribution_cfg"]["class_name"] in DISTRIBUTION_CLASSES


# --------------------------------------------------------------------------- 2. weights and fields


def test_nonfinite_weights_are_refused_naming_the_first_bad_key(tmp_path, shipped_state, env):
    from warpcrowd.evaluation import load_policy

    keys = [k for k, v in shipped_state["actor_state_dict"].items() if v.is_floating_point()]
    first, later = keys[2], keys[5]

    def edit(s):
        s["actor_state_dict"][first].view(-1)[0] = float("nan")
        s["actor_state_dict"][later].view(-1)[0] = float("inf")

    path = _variant(tmp_path, shipped_state, "nan.pt", edit)
    with pytest.raises(CheckpointError, match=rf"nan\.pt.*'{first}'.*non-finite"):
        load_policy(path, env)
    runner = _runner(env, shipped_state)                       # --resume
    before = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
    with pytest.raises(CheckpointError, match=rf"'{first}'.*non-finite"):
        runner.load(path)
    assert all(torch.equal(v, runner.alg.actor.state_dict()[k]) for k, v in before.items())


def test_non_tensor_state_dict_values_are_refused_naming_the_key(tmp_path, shipped_state, env):
    from warpcrowd.evaluation import load_policy
    from warpcrowd.policy import build_actor

    key = next(iter(shipped_state["actor_state_dict"]))
    path = _variant(tmp_path, shipped_state, "strs.pt",
                    lambda s: s["actor_state_dict"].update({k: "x" for k in s["actor_state_dict"]}))
    with pytest.raises(CheckpointError, match=rf"strs\.pt.*'{key}'.*str"):
        load_policy(path, env)
    actor = build_actor(env.get_observations(), shipped_state["infos"]["runner_cfg"])
    bad = dict(shipped_state["actor_state_dict"])
    bad[key] = [1.0, 2.0]
    with pytest.raises(CheckpointError, match=rf"'{key}'.*list"):
        check_state_dict(actor, bad, what="actor")


def test_malformed_iter_and_saved_config_are_checkpoint_errors_naming_the_key(tmp_path, shipped_state, env):
    runner = _runner(env, shipped_state)
    before = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
    for it in ("abc", 2.5, True, -3):
        path = _variant(tmp_path, shipped_state, "iter.pt", lambda s: s.update(iter=it))
        with pytest.raises(CheckpointError, match=r"iter\.pt.*'iter'"):
            runner.load(path)
    assert all(torch.equal(v, runner.alg.actor.state_dict()[k]) for k, v in before.items())   # nothing half-loaded
    for value, field in (("x", "camera.history"), ([2], "camera.history"), (5, "camera.extra_cameras")):
        key = field.split(".")[1]
        path = _variant(tmp_path, shipped_state, "cfg.pt",
                        lambda s: s["infos"]["warpcrowd_cfg"]["camera"].update({key: value}))
        with pytest.raises(CheckpointError, match=rf"cfg\.pt.*{field}"):
            runner.init_from(path)                             # --init_from
    path = _variant(tmp_path, shipped_state, "cam.pt", lambda s: s["infos"]["warpcrowd_cfg"].update(camera="x"))
    with pytest.raises(CheckpointError, match=r"cam\.pt.*camera"):
        runner.init_from(path)


# ------------------------------------------------------------------------------- 3. the kernel


def test_a_nonfinite_speed_action_stops_the_robot():
    """A NaN speed action means "stop" (a0 = -1), not half the top speed (a0 = 0); a non-finite heading or camera
    action is 0; every one is counted."""
    from warpcrowd.task import WarpCrowdEnv

    e = WarpCrowdEnv(WarpCrowdConfig(num_envs=3, device="cpu", scene=SceneConfig(num_layouts=2),
                                     crowd=CrowdConfig(max_pedestrians=6)))
    w = e.world
    before = int(w.bad_action_count.numpy()[0])
    a = torch.zeros(3, 3)
    a[0, 0] = float("nan")
    a[1, 0] = float("inf")
    a[2, 1], a[2, 2] = float("nan"), float("-inf")
    w.set_actions(wp.from_torch(a.contiguous()))
    cmd = wp.to_torch(w.cmd_vel)
    clean = wp.to_torch(w.actions_clean)
    assert int(w.bad_action_count.numpy()[0]) == before + 4
    assert torch.equal(cmd[0], torch.zeros(2)) and torch.equal(cmd[1], torch.zeros(2))
    assert clean[0].tolist() == [-1.0, 0.0, 0.0] and clean[1].tolist() == [-1.0, 0.0, 0.0]
    assert clean[2].tolist() == [0.0, 0.0, 0.0]
    assert float(torch.linalg.norm(cmd[2])) == pytest.approx(0.5 * e.cfg.robot.max_speed_mps, rel=1e-6)


# --------------------------------------------------------------------------------- 4. exports


def test_torchscript_export_that_does_not_fit_the_env_is_refused_at_start(capsys):
    from train.eval import main

    err = _exit_2(main, EVAL_FAST + ["--checkpoint", SHIPPED_JIT, "--set", "camera.history=2"], capsys)
    assert "policy.pt" in err and "'depth'" in err and "(2, 48, 64)" in err and "(4, 48, 64)" in err, err


def test_a_torchscript_policy_checks_its_inputs_on_every_call(env):
    """play.py and ensembles call the loaded export directly: a misfit is named there too, not a torch error."""
    from warpcrowd.evaluation import load_policy

    policy = load_policy(SHIPPED_JIT, env)
    obs = env.get_observations()
    assert policy(obs).shape == (1, 3)
    short = obs.clone()
    short["depth"] = obs["depth"][:, :2].clone()
    with pytest.raises(CheckpointError, match=r"'depth' has shape \(2, 48, 64\).*reads \(4, 48, 64\)"):
        policy(short)
    del short["waypoints"]
    with pytest.raises(CheckpointError, match=r"\['waypoints'\]"):
        policy(short)


def test_loading_a_torchscript_policy_into_an_env_it_does_not_fit_names_the_file():
    """The check runs in load_policy, so play.py, export.py and ensembles refuse a misfit before the first step."""
    from warpcrowd.config import CameraConfig
    from warpcrowd.evaluation import load_policy
    from warpcrowd.task import WarpCrowdEnv

    short = WarpCrowdEnv(WarpCrowdConfig(num_envs=1, device="cpu", scene=SceneConfig(num_layouts=2),
                                         crowd=CrowdConfig(max_pedestrians=4), camera=CameraConfig(history=2)))
    with pytest.raises(CheckpointError, match=r"policy\.pt.*'depth' has shape \(2, 48, 64\).*reads \(4, 48, 64\)"):
        load_policy(SHIPPED_JIT, short)


def test_an_export_given_where_a_checkpoint_is_needed_is_named_as_such():
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(SHIPPED_JIT)
    msg = str(e.value)
    assert "TorchScript export" in msg and "model_N.pt" in msg and "corrupt" not in msg


# ------------------------------------------------------------------------------ 5. export.py


def _privileged(tmp_path, state, env) -> str:
    from warpcrowd.policy import build_actor

    def edit(s):
        rc = s["infos"]["runner_cfg"]
        rc["obs_groups"]["actor"] = rc["obs_groups"]["actor"] + ["privileged"]
        s["infos"]["obs_groups"] = rc["obs_groups"]
        s["infos"]["warpcrowd_cfg"]["train"]["privileged_actor"] = True
        s["actor_state_dict"] = build_actor(env.get_observations(), rc).state_dict()

    return _variant(tmp_path, state, "priv.pt", edit)


def test_export_refuses_an_existing_file_as_out(tmp_path, capsys):
    from train.export import main

    f = tmp_path / "taken"
    f.write_text("keep me")
    err = _exit_2(main, ["--checkpoint", SHIPPED, "--out", str(f)], capsys)
    assert "--out" in err and "taken" in err and f.read_text() == "keep me"


def test_export_mirror_of_a_privileged_actor_and_a_mixed_ensemble_are_clear_errors(tmp_path, shipped_state, env,
                                                                                   capsys):
    from train.export import main

    priv = _privileged(tmp_path, shipped_state, env)
    err = _exit_2(main, ["--checkpoint", priv, "--mirror", "--out", str(tmp_path / "m")], capsys)
    assert "--mirror" in err and "privileged" in err, err
    err = _exit_2(main, ["--checkpoint", SHIPPED, priv, "--out", str(tmp_path / "e")], capsys)
    assert "ensemble" in err and "priv.pt" in err and "privileged" in err, err
    assert not os.path.exists(tmp_path / "m") and not os.path.exists(tmp_path / "e")


def test_export_of_weights_that_give_nonfinite_actions_fails_and_writes_nothing(tmp_path, shipped_state, capsys):
    """Finite weights whose actions overflow to inf: the ONNX check's diff is NaN; no file may be exported."""
    from train.export import main

    last = [k for k in shipped_state["actor_state_dict"] if k.startswith("mlp.") and k.endswith(".weight")][-1]
    path = _variant(tmp_path, shipped_state, "huge.pt", lambda s: s["actor_state_dict"][last].fill_(3e38))
    out = tmp_path / "out"
    err = _exit_2(main, ["--checkpoint", path, "--out", str(out)], capsys)
    assert "huge.pt" in err and ("not finite" in err or "diff" in err), err
    assert not out.exists() or not [f for f in os.listdir(out) if not f.startswith(".")]


def test_export_whose_onnx_file_disagrees_with_torch_leaves_out_as_it_was(tmp_path, capsys, monkeypatch):
    """A good export lands in --out; one whose ONNX check fails (here: ONNX Runtime's actions off by 0.01) exits 2
    and leaves the earlier export untouched, with no staging folder left behind."""
    import hashlib

    import warpcrowd.policy as wpolicy
    from train.export import main

    out = tmp_path / "out"
    assert main(["--checkpoint", SHIPPED, "--out", str(out)]) == 0
    assert "max |diff|" in capsys.readouterr().out
    assert sorted(os.listdir(out)) == ["policy.onnx", "policy.pt", "policy_io.json"]
    digest = {f: hashlib.sha256((out / f).read_bytes()).hexdigest() for f in os.listdir(out)}
    real = wpolicy.onnx_actions
    monkeypatch.setattr(wpolicy, "onnx_actions", lambda path, obs: real(path, obs) + 0.01)
    err = _exit_2(main, ["--checkpoint", SHIPPED, "--mirror", "--out", str(out)], capsys)
    assert "max |diff| = 1.00e-02" in err and "nothing written" in err, err
    assert {f: hashlib.sha256((out / f).read_bytes()).hexdigest() for f in os.listdir(out)} == digest
    assert sorted(os.listdir(tmp_path)) == ["out"]


def test_export_refuses_nan_weights(tmp_path, shipped_state, capsys):
    from train.export import main

    key = next(k for k, v in shipped_state["actor_state_dict"].items() if v.is_floating_point())
    path = _variant(tmp_path, shipped_state, "nanw.pt", lambda s: s["actor_state_dict"][key].fill_(float("nan")))
    err = _exit_2(main, ["--checkpoint", path, "--out", str(tmp_path / "o")], capsys)
    assert "nanw.pt" in err and "non-finite" in err and key in err, err


# -------------------------------------------------------------------------------- 6. eval.py


def test_eval_checks_out_and_example_trial_at_start(tmp_path, capsys):
    from train.eval import main

    base = EVAL_FAST + ["--baseline", "follow"]
    err = _exit_2(main, base + ["--out", str(tmp_path)], capsys)
    assert "--out" in err and "directory" in err, err
    blocker = tmp_path / "file"
    blocker.write_text("")
    err = _exit_2(main, base + ["--out", str(blocker / "sub" / "r.json")], capsys)
    assert "--out" in err and "file" in err, err
    for bad in ("9999", "-1", "3"):
        err = _exit_2(main, EVAL_FAST[:1] + ["3"] + EVAL_FAST[2:] + ["--baseline", "follow", "--example_trial", bad],
                      capsys)
        assert f"--example_trial={bad}" in err and "0 .. 2" in err, err
    np.testing.assert_equal(os.listdir(tmp_path), ["file"])
