"""Domain randomisation (config.randomization): robot mass, traction, depth noise and action latency, drawn per
world at reset."""

import numpy as np
import pytest
import torch
import warp as wp

from warpcrowd.config import ConfigError, CrowdConfig, RandomizationConfig, SceneConfig, WarpCrowdConfig

wp.config.log_level = wp.LOG_WARNING


def make_env(**dr):
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=4, device="cpu", scene=SceneConfig(num_layouts=2),
                          crowd=CrowdConfig(max_pedestrians=2, density_ppm2=0.0),
                          randomization=RandomizationConfig(**dr))
    return WarpCrowdEnv(cfg)


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"randomization.robot_mass_scale\[0\]"):
        RandomizationConfig(robot_mass_scale=(0.1, 1.0))
    with pytest.raises(ConfigError, match=r"randomization.robot_mass_scale\[1\]"):
        RandomizationConfig(robot_mass_scale=(1.5, 1.0))
    with pytest.raises(ConfigError, match="randomization.action_latency_prob"):
        RandomizationConfig(action_latency_prob=1.5)
    with pytest.raises(ConfigError,
                       match=r"randomization.traction_scale\[0\]=0.05 is out of range; allowed \[0.1, 4.0\]"):
        RandomizationConfig(traction_scale=(0.05, 1.0))
    with pytest.raises(ConfigError, match=r"randomization.depth_noise_scale\[1\]"):
        RandomizationConfig(depth_noise_scale=(2.0, 1.0))
    with pytest.raises(ConfigError, match=r"randomization.depth_noise_scale=.* must be \(low, high\)"):
        RandomizationConfig(depth_noise_scale=1.0)
    cfg = WarpCrowdConfig.from_dict({"randomization": {"robot_mass_scale": [0.8, 1.2],     # JSON lists
                                                       "traction_scale": [0.5, 1.0]}})
    assert cfg.randomization.robot_mass_scale == (0.8, 1.2) and cfg.randomization.traction_scale == (0.5, 1.0)
    assert cfg.randomization.enabled
    assert not RandomizationConfig().enabled
    assert RandomizationConfig(depth_noise_scale=(0.0, 2.0)).enabled


def velocity_after(env, action, steps):
    """Planar velocity (vx, vy, omega) [m/s, rad/s] after ``steps`` control steps of ``action`` from rest."""
    env.reset_trials(np.zeros(4, np.int32), np.arange(4, dtype=np.int32), np.arange(4, dtype=np.int32), np.zeros(4))
    a = torch.tensor(action, dtype=torch.float32).repeat(4, 1)
    for _ in range(steps):
        env.step(a)
    return env.robot_pose()[1].numpy()


def forward_speed_after(env, steps=3):
    """Robot speed [m/s] along its heading after ``steps`` control steps of full-speed-ahead from rest."""
    vel = velocity_after(env, [1.0, 0.0, 0.0], steps)  # speed +1 = max speed, heading and camera straight ahead
    return np.linalg.norm(vel[:, :2], axis=1)


def test_heavier_robot_accelerates_as_its_drive_saturates():
    """The drive saturates at nominal mass x max accel: a robot 2x as heavy gains speed half as fast."""
    nominal = make_env()
    heavy = make_env(robot_mass_scale=(2.0, 2.0))
    m0 = nominal.world.robot_mass0_kg.numpy()
    rb = heavy.world.robot_body.numpy()
    np.testing.assert_allclose(heavy.world.model.body_mass.numpy()[rb], 2.0 * m0, rtol=1e-6)
    np.testing.assert_allclose(heavy.world.model.body_inv_mass.numpy()[rb], 0.5 / m0, rtol=1e-6)
    np.testing.assert_allclose(nominal.world.model.body_mass.numpy()[rb], m0, rtol=0)
    v0 = forward_speed_after(nominal, 3)             # 0.3 s at 1.5 m/s^2: ~0.45 m/s, below the 1.2 m/s cap
    v2 = forward_speed_after(heavy, 3)
    assert np.all(v0 > 0.3) and np.all(v0 < 1.0)
    np.testing.assert_allclose(v2 / v0, 0.5, atol=0.08)


def test_randomisation_at_unit_factors_is_the_nominal_run():
    """Randomisation switched on with every factor at 1 leaves the robot's mass, inertia and their inverses bit
    for bit as the model has them, and the episode bit for bit as it was: a factor measured against the nominal
    run is then the factor alone (a recomputed inverse inertia, 1 ulp off, had moved 39 of 360 trials)."""
    nominal, unit = make_env(), make_env(action_latency_prob=1e-9)
    assert unit.cfg.randomization.enabled
    rb = nominal.world.robot_body.numpy()
    for name in ("body_mass", "body_inv_mass", "body_inertia", "body_inv_inertia"):
        np.testing.assert_array_equal(getattr(unit.world.model, name).numpy()[rb],
                                      getattr(nominal.world.model, name).numpy()[rb], err_msg=name)
    a = torch.tensor([[1.0, 0.3, 0.5]]).repeat(4, 1)       # full speed, veering, the camera turning
    for env in (nominal, unit):
        env.reset_trials(np.zeros(4, np.int32), np.arange(4, dtype=np.int32), np.arange(4, dtype=np.int32),
                         np.zeros(4))
        for _ in range(10):
            env.step(a)
    for x, y in zip(nominal.robot_pose(), unit.robot_pose()):
        assert torch.equal(x, y)


def test_slippery_floor_halves_the_acceleration():
    """traction_scale 0.5 halves the drive's acceleration limit: from rest, under saturation, half the speed."""
    nominal = make_env()
    slippery = make_env(traction_scale=(0.5, 0.5))
    np.testing.assert_array_equal(slippery.world.robot_traction_scale.numpy(), 0.5)
    v0 = forward_speed_after(nominal, 3)             # 0.3 s at 1.5 m/s^2: ~0.45 m/s, below the 1.2 m/s cap
    v_half = forward_speed_after(slippery, 3)
    np.testing.assert_allclose(v_half / v0, 0.5, atol=0.08)


def test_slippery_floor_halves_the_turning_acceleration():
    """The wheels also turn the base: traction 0.5 halves the yaw acceleration limit (6 rad/s^2), so a turn from
    rest, saturated (kd (omega_d - omega) > 6 while omega < 1.4 rad/s), gains yaw rate half as fast."""
    turn = [-1.0, 0.0, 1.0]                          # stand still (speed -1 = 0 m/s), camera pi/4 left
    w0 = velocity_after(make_env(), turn, 2)[:, 2]   # 0.2 s at 6 rad/s^2: ~1.2 rad/s, below the 2 rad/s cap
    w_half = velocity_after(make_env(traction_scale=(0.5, 0.5)), turn, 2)[:, 2]
    assert np.all(w0 > 0.8)
    np.testing.assert_allclose(w_half / w0, 0.5, atol=0.08)


def test_new_factors_draw_after_the_old_ones():
    """Adding traction and noise draws leaves a run's mass and latency draws as they were (a fixed draw order)."""
    old = make_env(robot_mass_scale=(0.8, 1.25), action_latency_prob=0.5)
    new = make_env(robot_mass_scale=(0.8, 1.25), action_latency_prob=0.5, traction_scale=(0.5, 1.0),
                   depth_noise_scale=(0.0, 3.0))
    np.testing.assert_array_equal(new.world.robot_mass_scale.numpy(), old.world.robot_mass_scale.numpy())
    np.testing.assert_array_equal(new.world.action_latency_steps.numpy(), old.world.action_latency_steps.numpy())
    t, k = new.world.robot_traction_scale.numpy().copy(), new.world.depth_noise_scale.numpy().copy()
    assert np.all((t >= 0.5) & (t <= 1.0)) and len(set(np.round(t, 6))) == 4
    assert np.all((k >= 0.0) & (k <= 3.0)) and len(set(np.round(k, 6))) == 4
    assert new.depth.noise_scale is new.world.depth_noise_scale    # the sensor reads the world's draw
    new._reset_worlds(torch.tensor([0, 0, 1, 0], dtype=torch.int32))
    t2, k2 = new.world.robot_traction_scale.numpy(), new.world.depth_noise_scale.numpy()
    assert t2[2] != t[2] and k2[2] != k[2] and np.array_equal(np.delete(t2, 2), np.delete(t, 2))


def test_mass_scale_is_drawn_per_world_in_range_and_redrawn_at_reset():
    env = make_env(robot_mass_scale=(0.8, 1.25))
    k1 = env.world.robot_mass_scale.numpy().copy()
    assert np.all((k1 >= 0.8) & (k1 <= 1.25)) and len(set(np.round(k1, 6))) == 4
    env._reset_worlds(torch.tensor([1, 0, 0, 0], dtype=torch.int32))
    k2 = env.world.robot_mass_scale.numpy()
    assert k2[0] != k1[0] and np.array_equal(k2[1:], k1[1:])


def test_action_latency_applies_the_previous_command():
    late = make_env(action_latency_prob=1.0)
    assert late.world.action_latency_steps.numpy().tolist() == [1, 1, 1, 1]
    g = torch.Generator().manual_seed(0)
    cmds = [torch.rand((4, 3), generator=g) * 2 - 1 for _ in range(3)]
    late.step(cmds[0])
    assert torch.equal(late.actions, torch.zeros((4, 3)))           # nothing pending after a reset
    late.step(cmds[1])
    torch.testing.assert_close(late.actions, cmds[0])
    late.step(cmds[2])
    torch.testing.assert_close(late.actions, cmds[1])
    on_time = make_env()
    on_time.step(cmds[0])
    torch.testing.assert_close(on_time.actions, cmds[0])


def test_run_cli_sets_and_checks_randomization():
    import importlib.util
    import os

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location("run_cli", os.path.join(root, "train", "run.py"))
    run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run)
    with pytest.raises(ConfigError, match="randomization.action_latency_prob"):
        run.main(["--device", "cpu", "--num_envs", "2", "--action_latency_prob", "2.0"])
    with pytest.raises(ConfigError, match=r"randomization.robot_mass_scale\[0\]"):
        run.main(["--device", "cpu", "--num_envs", "2", "--robot_mass_scale", "0.1:1.0"])
    with pytest.raises(ConfigError, match=r"randomization.traction_scale\[1\]"):
        run.main(["--device", "cpu", "--num_envs", "2", "--traction_scale", "1.0:0.5"])
    with pytest.raises(ConfigError, match=r"randomization.depth_noise_scale\[1\]"):
        run.main(["--device", "cpu", "--num_envs", "2", "--depth_noise_scale", "0:11"])
