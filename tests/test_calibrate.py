"""Crowd calibration (warpcrowd.calibrate, CPU): its gradient, that gradient descent lowers the loss, the CLI,
and that the written file configures training (train/run.py --config)."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING

from warpcrowd import calibrate as C  # noqa: E402
from warpcrowd.cli import config_from_args, load_config_file  # noqa: E402
from warpcrowd.config import ConfigError  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
THETA = np.array([1.34, 0.5, 1000.0, 0.12], np.float32)


def test_weidmann_reference():
    assert np.allclose(C.weidmann_speed_mps([0.5, 1.0, 1.6]), [1.298, 1.058, 0.762], atol=1e-3)


def test_corridor_gradient_matches_finite_differences():
    """One backpropagation chunk (no warm-up), so the tape's gradient is exact: directional derivatives in
    log-parameters (relative steps) along random directions, and the two dominant parameters alone.
    (A's gradient is ~1e-8 here, below the finite differences' float32 noise, so it is not checked alone.)"""
    cor = C.PeriodicCorridor(C.CorridorSetup(densities_ppm2=(0.5, 1.0), width_m=2.5, length_m=6.0,
                                             warmup_s=0.0, measure_s=0.1, truncation_s=0.1))
    L, v, g = cor.simulate(THETA)
    assert np.isfinite(L) and np.all(np.isfinite(g))
    rng = np.random.default_rng(0)
    h = 0.05
    for _ in range(3):
        u = rng.standard_normal(4)
        u /= np.linalg.norm(u)
        ad = float(np.sum(g * THETA * u))                       # d L / d log(theta) . u
        fd = (cor.simulate(THETA * np.exp(h * u), False)[0] - cor.simulate(THETA * np.exp(-h * u), False)[0]) / (2 * h)
        assert abs(fd) > 1e-5 and abs(ad - fd) / max(abs(ad), abs(fd)) < 1e-2, (u, ad, fd)
    for i, step in ((0, 0.03), (3, 0.005)):                     # desired speed, interaction range
        e = np.zeros(4, np.float32)
        e[i] = step
        fd = (cor.simulate(THETA + e, False)[0] - cor.simulate(THETA - e, False)[0]) / (2 * step)
        assert abs(g[i] - fd) / max(abs(g[i]), abs(fd)) < 1e-2, (C.PARAM_NAMES[i], g[i], fd)


def test_calibration_reduces_its_loss_on_a_small_case():
    cor = C.PeriodicCorridor(C.CorridorSetup(densities_ppm2=(0.6, 1.4), width_m=2.5, length_m=6.0,
                                             warmup_s=0.5, measure_s=0.5))
    start = np.array([1.0, 0.5, 1000.0, 0.12])                 # walkers far too slow for Weidmann
    best, history = C.fit(cor, start, iterations=8, lr=0.05)
    losses = [h["loss"] for h in history]
    assert losses[0] > 0.02, losses
    assert best["loss"] < 0.5 * losses[0], losses
    assert best["params"]["desired_speed_mean_mps"] > 1.0      # it sped them up
    for n, (lo, hi) in C.BOUNDS.items():
        assert lo <= best["params"][n] <= hi


def test_cli_writes_a_config_that_training_loads(tmp_path, capsys):
    out, png = tmp_path / "cal.json", tmp_path / "cal.png"
    assert C.main(["--out", str(out), "--plot", str(png), "--iterations", "2", "--densities", "0.8",
                   "--width_m", "2.5", "--length_m", "6", "--warmup_s", "0.2", "--measure_s", "0.2"]) == 0
    rec = json.loads(out.read_text())
    assert set(rec) == {"crowd", "meta"} and set(rec["crowd"]) == set(C.PARAM_NAMES)
    assert len(rec["meta"]["loss_history"]) == 3 and "machine" in rec["meta"] and "command" in rec["meta"]
    assert png.stat().st_size > 1000
    cfg = load_config_file(str(out))
    for n, v in rec["crowd"].items():
        assert getattr(cfg.crowd, n) == pytest.approx(v)

    sys.path.insert(0, os.path.join(ROOT, "train"))
    import run as train_run

    # the file's values are kept unless a flag is given; given flags override it
    (tmp_path / "full.json").write_text(json.dumps({"num_envs": 7, "crowd": rec["crowd"], "meta": {"x": 1}}))
    args = train_run.parse(["--config", str(tmp_path / "full.json"), "--device", "cpu"])
    cfg = config_from_args(args)
    assert cfg.num_envs == 7 and cfg.device == "cpu"
    assert cfg.crowd.repulsion_range_m == pytest.approx(rec["crowd"]["repulsion_range_m"])
    assert cfg.crowd.max_pedestrians == 48                     # not in the file, no flag: the default
    args = train_run.parse(["--config", str(tmp_path / "full.json"), "--num_envs", "3", "--max_pedestrians", "8"])
    cfg = config_from_args(args)
    assert cfg.num_envs == 3 and cfg.crowd.max_pedestrians == 8
    # without --config every flag applies as before
    cfg = config_from_args(train_run.parse(["--num_envs", "5"]))
    assert cfg.num_envs == 5 and cfg.crowd.repulsion_range_m == 0.12


def test_cli_and_config_file_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        C.parse(["--out", "x.json", "--iteration", "3"])
    assert e.value.code == 2 and "did you mean '--iterations'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        C.parse(["--iterations", "3"])                          # --out is required
    with pytest.raises(ConfigError, match="iterations"):
        C.main(["--out", str(tmp_path / "a.json"), "--iterations", "-1"])
    with pytest.raises(ConfigError, match="density"):
        C.main(["--out", str(tmp_path / "a.json"), "--densities", "9"])
    with pytest.raises(ConfigError, match="device"):
        C.main(["--out", str(tmp_path / "a.json"), "--device", "gpu"])
    with pytest.raises(ConfigError, match="no such file"):
        load_config_file(str(tmp_path / "missing.json"))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="JSON"):
        load_config_file(str(bad))
    bad.write_text(json.dumps({"crowd": {"relaxation_time_s": 99.0}}))
    with pytest.raises(ConfigError, match="crowd.relaxation_time_s"):
        load_config_file(str(bad))
    bad.write_text(json.dumps({"crowd": {"speed": 1.0}}))
    with pytest.raises(ConfigError, match="unknown keys"):
        load_config_file(str(bad))


def test_committed_calibration_result_is_a_valid_config():
    path = os.path.join(ROOT, "benchmarks", "results", "calibration_cpu.json")
    rec = json.load(open(path))
    cfg = load_config_file(path)
    assert cfg.crowd.desired_speed_mean_mps == pytest.approx(rec["crowd"]["desired_speed_mean_mps"])
    assert rec["meta"]["after"]["loss"] < rec["meta"]["before"]["loss"]
