"""Reliability: determinism on the CPU, nothing lost when a run is killed, bad input refused clearly."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from warpcrowd.config import ConfigError, CrowdConfig, SceneConfig, WarpCrowdConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COMMON = ["--num_envs", "2", "--device", "cpu", "--max_pedestrians", "4", "--num_layouts", "3",
          "--num_steps_per_env", "4", "--no_export"]


def _cfg(seed=0):
    return WarpCrowdConfig(num_envs=2, device="cpu", seed=seed, scene=SceneConfig(num_layouts=3),
                           crowd=CrowdConfig(max_pedestrians=4, density_ppm2=1.0))


def _episode(env, steps=6):
    g = torch.Generator().manual_seed(1)
    out = []
    for _ in range(steps):
        obs, rew, _, _ = env.step(torch.rand((2, 3), generator=g) * 2 - 1)
        out.append(torch.cat([obs["state"].flatten(), obs["depth"].flatten()[::97], rew]))
    return torch.stack(out)


def test_same_seed_same_episode_on_cpu():
    from warpcrowd.task import WarpCrowdEnv

    a = _episode(WarpCrowdEnv(_cfg(0)))
    b = _episode(WarpCrowdEnv(_cfg(0)))
    c = _episode(WarpCrowdEnv(_cfg(1)))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_same_seed_same_training_curve(tmp_path):
    from train.run import main

    for name in ("a", "b"):
        assert main(COMMON + ["--max_iterations", "2", "--seed", "3", "--log_dir", str(tmp_path / name)]) == 0
    sa = torch.load(tmp_path / "a" / "model_1.pt", weights_only=True)["actor_state_dict"]
    sb = torch.load(tmp_path / "b" / "model_1.pt", weights_only=True)["actor_state_dict"]
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


def test_killed_run_resumes_from_last_complete_checkpoint(tmp_path):
    """SIGKILL a training run while it writes checkpoints every iteration; every file left on disk is a
    complete checkpoint, and resuming from the newest continues its iteration count and optimizer."""
    log = tmp_path / "run"
    cmd = [sys.executable, os.path.join(ROOT, "train", "run.py")] + COMMON + [
        "--max_iterations", "200", "--save_interval", "1", "--log_dir", str(log)]
    env = dict(os.environ, PYTHONPATH=ROOT)
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 600
        while time.time() < deadline and len(list(log.glob("model_*.pt"))) < 3:
            time.sleep(0.2)
        assert len(list(log.glob("model_*.pt"))) >= 3, "training did not write checkpoints in time"
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    files = sorted(log.glob("model_*.pt"), key=lambda f: int(f.stem.split("_")[1]))
    for f in files:                                       # no torn file: every one loads
        torch.load(f, weights_only=True)
    assert not [f for f in log.iterdir() if f.name.endswith(".pt") and not f.name.startswith("model_")]
    newest = files[-1]
    it = torch.load(newest, weights_only=True)["iter"]
    from train.run import main

    out = tmp_path / "resumed"
    assert main(COMMON + ["--max_iterations", str(it + 2), "--resume", str(newest), "--log_dir", str(out)]) == 0
    assert torch.load(out / f"model_{it + 1}.pt", weights_only=True)["iter"] == it + 1


def test_bad_configs_are_refused_with_the_field_name():
    with pytest.raises(ConfigError, match="num_envs"):
        WarpCrowdConfig(num_envs=0)
    with pytest.raises(ConfigError, match="device"):
        WarpCrowdConfig(device="gpu7")
    with pytest.raises(ConfigError, match="camera.height_px"):
        WarpCrowdConfig.from_dict({"camera": {"height_px": 0}})
    with pytest.raises(ConfigError, match="contact.pain_threshold_N"):
        WarpCrowdConfig.from_dict({"contact": {"pain_threshold_N": -5.0}})
    with pytest.raises(ConfigError, match="crowd.density_ppm2"):
        WarpCrowdConfig.from_dict({"crowd": {"density_ppm2": float("nan")}})
    with pytest.raises(ConfigError, match="robot.max_speed_mps"):
        WarpCrowdConfig.from_dict({"robot": {"max_speed_mps": -1.0}})
    with pytest.raises(ConfigError, match="physics_hz"):
        WarpCrowdConfig.from_dict({"physics": {"physics_hz": 105.0}})


def test_impossible_density_and_bad_trial_ids():
    from warpcrowd.task import WarpCrowdEnv

    env = WarpCrowdEnv(_cfg())
    with pytest.raises(ConfigError, match="packing"):
        env.set_density(9.0)
    with pytest.raises(ConfigError, match="layout id"):
        env.world.force_episodes(layout=np.array([99, 0]))
    with pytest.raises(ConfigError, match="density"):
        env.world.force_episodes(density=np.array([-1.0, 0.0]))


def test_bad_stage_is_refused_and_left_alone(tmp_path):
    from scenes_usd.usd_io import StageError

    bad = tmp_path / "broken.usda"
    bad.write_text("#usda 1.0\n(\n  upAxis = \"Z\"\n")
    before = bad.read_bytes()
    cfg = _cfg()
    cfg.scene.stage_paths = [str(bad)]
    from warpcrowd.task import WarpCrowdEnv

    with pytest.raises(StageError, match="broken.usda"):
        WarpCrowdEnv(cfg)
    assert bad.read_bytes() == before


def test_resume_refuses_a_checkpoint_with_code(tmp_path):
    """A pickle with a __reduce__ payload is refused by the weights-only loader; the payload never runs."""
    import pickle

    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    bad = tmp_path / "evil.pt"
    torch.save({"actor_state_dict": Payload()}, bad, pickle_protocol=pickle.DEFAULT_PROTOCOL)
    from warpcrowd.checkpoint import CheckpointError, load_checkpoint

    with pytest.raises(CheckpointError, match="evil.pt"):
        load_checkpoint(bad)
    assert not marker.exists()


@pytest.mark.parametrize("flag", ["--init_from", "--resume"])
def test_bad_checkpoint_flag_is_one_line_and_status_2(tmp_path, capsys, flag):
    """A file that is not a checkpoint, given to train/run.py, is a clear one-line error (exit status 2, the
    file named), as a bad config value is, not a traceback."""
    from train.run import main
    from warpcrowd.cli import run_main

    bad = tmp_path / "notes.pt"
    bad.write_text("not a checkpoint")
    with pytest.raises(SystemExit) as e:
        run_main(lambda: main(COMMON + ["--max_iterations", "1", flag, str(bad), "--log_dir", str(tmp_path / "run")]))
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith("error: checkpoint") and "notes.pt" in err


def test_a_checkpoint_directory_resolves_to_its_newest_model_and_an_empty_one_is_refused(tmp_path):
    """``--checkpoint checkpoints/NAME`` (a directory): its highest model_N.pt by N, not by name (model_9 <
    model_50), else its policy.pt; a directory with neither, or a missing path, is an error naming it."""
    from warpcrowd.checkpoint import CheckpointError, resolve_policy_path

    run = tmp_path / "run"
    run.mkdir()
    for n in (9, 50, 10):
        (run / f"model_{n}.pt").write_bytes(b"x")
    (run / "policy.pt").write_bytes(b"x")
    (run / "model_best.pt").write_bytes(b"x")                     # not model_<N>.pt: ignored
    assert resolve_policy_path(run) == str(run / "model_50.pt")
    assert resolve_policy_path(run / "model_9.pt") == str(run / "model_9.pt")   # a file is taken as given
    export = tmp_path / "export"
    export.mkdir()
    (export / "policy.pt").write_bytes(b"x")
    assert resolve_policy_path(export) == str(export / "policy.pt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="empty.*no model_N.pt"):
        resolve_policy_path(tmp_path / "empty")
    with pytest.raises(CheckpointError, match="nowhere.*no such file or directory"):
        resolve_policy_path(tmp_path / "nowhere")
    # the shipped directory, as the README gives it
    root = os.path.join(os.path.dirname(__file__), "..")
    assert resolve_policy_path(os.path.join(root, "checkpoints", "h200_5m_look_tied")).endswith("model_50.pt")


def test_code_digest_names_the_code_on_disk_and_matches_gits_blobs(tmp_path):
    """``code_digest`` hashes the .py files under CODE_DIRS as on disk: a copy hashes the same, a changed byte does
    not, caches and notes are left out; in a clean clone it equals the same hash over ``git show HEAD:path``."""
    import hashlib
    import shutil

    from warpcrowd.device import CODE_DIRS, code_digest

    digest = code_digest(ROOT)
    assert len(digest) == 64 and digest == code_digest()
    for top in CODE_DIRS:
        shutil.copytree(os.path.join(ROOT, top), tmp_path / top, ignore=shutil.ignore_patterns("__pycache__"))
    assert code_digest(str(tmp_path)) == digest
    (tmp_path / "train" / "__pycache__").mkdir(exist_ok=True)
    (tmp_path / "train" / "__pycache__" / "eval.cpython-311.pyc").write_bytes(b"\0")
    (tmp_path / "train" / "NOTES.md").write_text("not code\n")
    assert code_digest(str(tmp_path)) == digest
    src = tmp_path / "kernels" / "crowd.py"
    src.write_bytes(src.read_bytes() + b"\n")
    assert code_digest(str(tmp_path)) != digest

    git = ["git", "-C", ROOT]
    listed = subprocess.run(git + ["ls-files", "--", *CODE_DIRS], capture_output=True, text=True)
    dirty = subprocess.run(git + ["status", "--porcelain", "--", *CODE_DIRS], capture_output=True, text=True)
    if listed.returncode != 0 or dirty.stdout.strip():
        pytest.skip("not a clean git checkout of the code (the comparison with git's blobs needs one)")
    h = hashlib.sha256()
    for path in sorted(p for p in listed.stdout.split() if p.endswith(".py")):   # git sorts bytewise, as sorted()
        blob = subprocess.run(git + ["show", f"HEAD:{path}"], capture_output=True, check=True).stdout
        h.update(path.encode() + b"\0" + blob + b"\0")
    assert h.hexdigest() == digest
