"""The task env against rsl-rl: runner iterations, fresh observations, resume, CLI errors, auto-reset."""

import os

import numpy as np
import pytest
import torch
import warp as wp

from physics_fixtures import forge_violations
from warpcrowd.config import ConfigError, CrowdConfig, SceneConfig, TaskConfig, WarpCrowdConfig

wp.config.log_level = wp.LOG_WARNING


def small_cfg(num_envs=4, peds=6, density=1.0, **kw):
    return WarpCrowdConfig(num_envs=num_envs, device="cpu", scene=SceneConfig(num_layouts=3),
                           crowd=CrowdConfig(max_pedestrians=peds, density_ppm2=density), **kw)


@pytest.fixture(scope="module")
def env():
    from warpcrowd.task import WarpCrowdEnv

    return WarpCrowdEnv(small_cfg())


def test_observation_groups_shapes_and_fresh_tensors(env):
    obs = env.get_observations()
    c = env.cfg
    assert obs["depth"].shape == (4, c.camera.history, c.camera.height_px, c.camera.width_px)
    assert obs["state"].shape == (4, 9) and obs["waypoints"].shape == (4, 2 * c.task.num_waypoints)
    assert obs["contact"].shape == (4, 6) and obs["aux_targets"].shape == (4, 3)
    before = {k: v.clone() for k, v in obs.items()}
    obs2, rew, dones, extras = env.step(torch.zeros(4, 3))
    # the previous TensorDict must not have been overwritten in place (rsl-rl keeps a reference)
    for k in before:
        assert torch.equal(obs[k], before[k]), k
        assert obs2[k].data_ptr() != obs[k].data_ptr(), k
    assert rew.shape == (4,) and dones.shape == (4,) and "time_outs" in extras
    for v in obs2.values():
        assert torch.isfinite(v).all()
    # the depth history holds real frames: some valid pixels, values in [0, 1]
    d = obs2["depth"]
    assert (d > 0).float().mean() > 0.3 and d.max() <= 1.0


def test_waypoints_lead_toward_goal(env):
    obs = env.get_observations()
    wpts = obs["waypoints"].view(4, -1, 2)
    # consecutive waypoints are spaced ~waypoint_spacing_m along the path
    gaps = torch.linalg.norm(wpts[:, 1:] - wpts[:, :-1], dim=-1)
    assert torch.all(gaps <= env.cfg.task.waypoint_spacing_m + 1e-3)
    assert torch.all(obs["state"][:, 6] > 0.0)           # goal distance


def test_violation_ends_episode_and_autoresets():
    """A world whose robot exceeds 130 N is done (terminated, not a time-out) and restarts at step 0."""
    from warpcrowd.task import WarpCrowdEnv

    e = WarpCrowdEnv(small_cfg(num_envs=2, peds=4, density=0.0))
    e.episode_length_buf[:] = 5
    forge_violations(e, [0])                             # the reduction's output after a violating step
    _, _, dones, extras = e.step(torch.zeros(2, 3))
    assert dones.tolist() == [1, 0]
    assert extras["time_outs"].tolist() == [False, False]
    assert e.episode_length_buf.tolist() == [0, 6]


def test_training_log_reports_the_density_actually_spawned():
    """Two pedestrian slots cannot hold 1 person/m^2 of a hallway: the log's effective density is the two
    people over the free area, below the drawn 1.0 (and the clamp is counted)."""
    from warpcrowd.task import WarpCrowdEnv

    cfg = small_cfg(num_envs=2, peds=2, density=1.0)
    cfg.train.num_steps_per_env = 1                      # flush the episode log every step
    e = WarpCrowdEnv(cfg)
    forge_violations(e, slice(None))                     # end both episodes now
    area = e.world.layout_free_area_host[e.world.world_layout.numpy()]
    _, _, dones, extras = e.step(torch.zeros(2, 3))
    assert dones.tolist() == [1, 1]
    log = extras["log"]
    assert float(log["density_ppm2"]) == pytest.approx(1.0)
    assert float(log["density_effective_ppm2"]) == pytest.approx(float(np.mean(2.0 / area)), rel=1e-5)
    assert float(log["density_effective_ppm2"]) < 0.5 and float(log["Health/spawn_clamped"]) >= 2


def test_nonfinite_actions_are_counted_not_propagated(env):
    a = torch.zeros(4, 3)
    a[0, 0] = float("nan")
    a[1, 1] = float("inf")
    before = env.health_counters()["nonfinite_actions"]
    obs, rew, _, _ = env.step(a)
    assert env.health_counters()["nonfinite_actions"] == before + 2
    assert all(torch.isfinite(v).all() for v in obs.values()) and torch.isfinite(rew).all()
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(3, 3))


def test_runner_two_iterations_and_resume(tmp_path):
    """The env passes through rsl-rl's OnPolicyRunner; resume continues from the saved iteration."""
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
    from train.run import main

    log = tmp_path / "run"
    common = ["--num_envs", "4", "--device", "cpu", "--max_pedestrians", "4", "--num_layouts", "3",
              "--num_steps_per_env", "4", "--no_export"]
    assert main(common + ["--max_iterations", "2", "--log_dir", str(log)]) == 0
    ck = log / "model_1.pt"
    assert ck.exists()
    saved = torch.load(ck, weights_only=True)
    assert saved["iter"] == 1
    log2 = tmp_path / "resumed"
    assert main(common + ["--max_iterations", "3", "--resume", str(ck), "--log_dir", str(log2)]) == 0
    resumed = torch.load(log2 / "model_2.pt", weights_only=True)
    assert resumed["iter"] == 2
    # optimizer state continued (Adam step counts grew), not restarted
    s0 = next(iter(saved["optimizer_state_dict"]["state"].values()))["step"]
    s1 = next(iter(resumed["optimizer_state_dict"]["state"].values()))["step"]
    assert float(s1) > float(s0)


def test_cli_typo_and_bad_values_exit_2(capsys):
    from train.run import main

    with pytest.raises(SystemExit) as e:
        main(["--num_env", "4"])
    assert e.value.code == 2
    assert "--num_envs" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="num_envs"):
        main(["--num_envs", "0", "--device", "cpu"])
    with pytest.raises(ConfigError, match="device"):
        main(["--device", "tpu"])
    with pytest.raises(ConfigError, match="substeps"):
        main(["--substeps", "0", "--device", "cpu"])


def test_run_set_overrides_reach_the_config_and_are_checked():
    from train.run import parse
    from warpcrowd.cli import apply_overrides, config_from_args

    args = parse(["--device", "cpu", "--set", "reward.violation=-30", "--set", "train.gamma=0.995"])
    cfg = config_from_args(args)
    apply_overrides(cfg, args.set)
    assert (cfg.reward.violation, cfg.train.gamma) == (-30.0, 0.995)
    assert isinstance(cfg.reward.violation, float)
    from train.run import main

    with pytest.raises(ConfigError, match="unknown key 'violaton'"):
        main(["--device", "cpu", "--set", "reward.violaton=-30"])
    with pytest.raises(ConfigError, match=r"reward.violation=30.0 is out of range; allowed \[-10000.0, 0.0\]"):
        main(["--device", "cpu", "--set", "reward.violation=30"])      # a penalty with the wrong sign
    with pytest.raises(ConfigError, match="reward.goal"):
        main(["--device", "cpu", "--set", "reward.goal=-1"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        main(["--device", "cpu", "--set", "reward.goal"])


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="crowd.density_ppm2"):
        CrowdConfig(density_ppm2=-1.0)
    with pytest.raises(ConfigError, match="task.episode_length_s"):
        TaskConfig(episode_length_s=0.0)
    with pytest.raises(ConfigError, match="contact.pain_threshold_N"):
        WarpCrowdConfig.from_dict({"contact": {"pain_threshold_N": 0.0}})
    with pytest.raises(ConfigError, match="unknown"):
        WarpCrowdConfig.from_dict({"crowd": {"densty": 1.0}})
    with pytest.raises(ConfigError, match="camera.width_px"):
        WarpCrowdConfig.from_dict({"camera": {"width_px": 0}})


def test_density_changes_at_reset_without_rebuild(env):
    n_before = env.world.model.body_count
    env.set_density(0.0)
    env.reset_trials(np.zeros(4, np.int32), np.zeros(4, np.int32), np.arange(4, dtype=np.int32), np.zeros(4))
    assert env.world.world_num_peds.numpy().tolist() == [0, 0, 0, 0]
    env.reset_trials(np.zeros(4, np.int32), np.zeros(4, np.int32), np.arange(4, dtype=np.int32), np.full(4, 1.0))
    n = env.world.world_num_peds.numpy()
    assert np.all(n > 0) and env.world.model.body_count == n_before
    # parked slots are far below the floor
    q = env.world.state_0.body_q.numpy()
    act = env.world.ped_active.numpy().astype(bool)
    fb = env.world.ped_first_body.numpy()
    assert np.all(q[fb[~act], 2] < -40.0) and np.all(np.abs(q[fb[act], 2] - 0.9) < 1e-3)


def test_parked_slots_are_switched_off_for_the_solver(env):
    """Parked slots: bodies KINEMATIC, joints disabled, and they do not move; active slots: the reverse."""
    import newton
    import torch

    w = env.world
    env.reset_trials(np.zeros(4, np.int32), np.zeros(4, np.int32), np.arange(4, dtype=np.int32),
                     np.array([0.0, 0.0, 1.0, 1.0]))                    # worlds 0, 1 empty; 2, 3 full
    act = w.ped_active.numpy().astype(bool)
    assert not act[:2].any() and act[2:].all()
    bodies = w.ped_first_body.numpy()[..., None] + np.arange(3)        # (N, P, 3) torso, left leg, right leg
    joints = w.ped_root_joint.numpy()[..., None] + np.arange(3)        # root, left hip, right hip
    flags, enabled = w.model.body_flags.numpy(), w.model.joint_enabled.numpy()
    assert np.all(flags[bodies[~act]] == int(newton.BodyFlags.KINEMATIC))
    assert np.all(flags[bodies[act]] == int(newton.BodyFlags.DYNAMIC))
    assert not enabled[joints[~act]].any() and enabled[joints[act]].all()
    assert flags[w.robot_body.numpy()].tolist() == [int(newton.BodyFlags.DYNAMIC)] * 4
    q0 = w.state_0.body_q.numpy()[bodies[~act]]
    for _ in range(2):
        env.step(torch.zeros((4, 3)))
    assert np.array_equal(w.ped_active.numpy().astype(bool), act)       # no episode ended in two steps
    assert np.array_equal(q0, w.state_0.body_q.numpy()[bodies[~act]])   # parked bodies stay exactly put
    # a re-draw at a higher density turns slots back on: they fall under gravity and are held by their joints
    env.reset_trials(np.zeros(4, np.int32), np.zeros(4, np.int32), np.arange(4, dtype=np.int32), np.full(4, 1.0))
    act2 = w.ped_active.numpy().astype(bool)
    assert (act2 & ~act).any()
    flags = w.model.body_flags.numpy()
    assert np.all(flags[bodies[act2]] == int(newton.BodyFlags.DYNAMIC))
    torso = w.ped_first_body.numpy()
    xy0 = w.state_0.body_q.numpy()[torso[:2], :2]
    for _ in range(3):
        env.step(torch.zeros((4, 3)))
    q = w.state_0.body_q.numpy()
    assert np.all(np.abs(q[torso[act2], 2] - env.cfg.pedestrian.hip_height_m) < 0.05)   # upright, held by the root
    walked = np.linalg.norm(q[torso[:2], :2] - xy0, axis=-1)             # the slots of worlds 0, 1 were parked before
    assert walked.max() > 0.1                                            # they move again (not frozen as kinematic)


def test_parked_slots_solved_or_not_give_the_same_walkers(env):
    """``physics.park_kinematic=False`` (the benchmarks' switch) keeps parked slots DYNAMIC and solved, held 50 m
    down by their root anchors; the active bodies move the same either way (a parked slot touches nothing)."""
    import newton
    import torch

    from warpcrowd.task import WarpCrowdEnv

    from warpcrowd.config import PhysicsConfig

    solved = WarpCrowdEnv(small_cfg(physics=PhysicsConfig(park_kinematic=False)))
    density = np.array([0.0, 0.5, 1.0, 1.0])
    trajectories = []
    for e in (env, solved):
        e.reset_trials(np.zeros(4, np.int32), np.zeros(4, np.int32), np.arange(4, dtype=np.int32), density)
        for _ in range(3):
            e.step(torch.full((4, 3), 0.5))
        trajectories.append((e.world.ped_active.numpy().astype(bool), e.world.state_0.body_q.numpy()))
    w = solved.world
    act = trajectories[1][0]
    assert (~act).any() and act.any()
    bodies = w.ped_first_body.numpy()[..., None] + np.arange(3)
    joints = w.ped_root_joint.numpy()[..., None] + np.arange(3)
    assert np.all(w.model.body_flags.numpy()[bodies[~act]] == int(newton.BodyFlags.DYNAMIC))
    assert w.model.joint_enabled.numpy()[joints[~act]].all()
    assert np.all(trajectories[1][1][bodies[~act], 2] < -40.0)          # held down there by the root anchor
    assert np.array_equal(trajectories[0][0], act)
    live = np.concatenate([bodies[act].ravel(), w.robot_body.numpy()])
    np.testing.assert_allclose(trajectories[0][1][live], trajectories[1][1][live], atol=1e-5)


def test_start_ramp_scales_the_drive_command_from_zero_to_full_speed():
    """robot.start_ramp_s: at control step k of an episode the velocity the drive is given is (k + 1) dt / T
    times what the controller commanded, then the command itself from step T / dt on; a reset starts it again."""
    from warpcrowd.config import RobotConfig
    from warpcrowd.task import WarpCrowdEnv

    env = WarpCrowdEnv(small_cfg(num_envs=2, peds=2, density=0.2, robot=RobotConfig(start_ramp_s=0.5)))
    w, dt = env.world, env.step_dt
    a = torch.tensor([[1.0, 0.0, 0.0], [0.5, 0.3, 0.0]])
    factors = []
    for _ in range(8):
        w.set_actions(wp.from_torch(a.clone()))                 # the command as the controller gives it
        raw = wp.to_torch(w.cmd_vel).clone()
        k = env.episode_length_buf.clone()
        env.step(a.clone())
        ramped = wp.to_torch(w.cmd_vel)
        assert raw.norm(dim=1).min() > 0.1
        factor = ramped.norm(dim=1) / raw.norm(dim=1)
        expected = torch.clamp((k.float() + 1.0) * dt / 0.5, max=1.0)
        torch.testing.assert_close(factor, expected, atol=1e-5, rtol=0)
        torch.testing.assert_close(ramped / ramped.norm(dim=1, keepdim=True), raw / raw.norm(dim=1, keepdim=True))
        factors.append(factor[0].item())
    assert factors[0] == pytest.approx(0.2, abs=1e-5) and factors[-1] == pytest.approx(1.0)
    with torch.inference_mode():                               # world 1 starts a new episode: its ramp restarts
        env._reset_worlds(torch.tensor([0, 1], dtype=torch.int32))
    assert env.start_ramp_factor().tolist() == pytest.approx([1.0, 0.2])
    with pytest.raises(ConfigError, match="robot.start_ramp_s"):
        RobotConfig(start_ramp_s=-1.0).validate()


def _spy_reward_terms(monkeypatch) -> dict:
    """A dict that holds each env step's scaled reward terms (rewards.compute wrapped where the task calls it)."""
    from warpcrowd import rewards

    seen = {}
    compute = rewards.compute

    def spy(reward_cfg, ctx):
        total, terms = compute(reward_cfg, ctx)
        seen.update(terms)
        return total, terms

    monkeypatch.setattr("warpcrowd.task.reward_terms.compute", spy)
    return seen


def _drive_forward_back_stand(env):
    """Drive one world's robot toward its goal for 2 s, away from it for 1.6 s, then brake for 1.4 s; yields
    (phase, reward) after each control step and checks that the episode does not end."""
    for phase, steps in (("forward", 20), ("back", 16), ("stand", 14)):
        for _ in range(steps):
            g = env.get_observations()["state"][0, 7:9]           # unit vector to the goal, robot frame
            heading = float(torch.atan2(g[1], g[0])) / np.pi + (1.0 if phase == "back" else 0.0)
            heading = (heading + 1.0) % 2.0 - 1.0
            _, rew, dones, _ = env.step(torch.tensor([[-1.0 if phase == "stand" else 1.0, heading, 0.0]]))
            assert int(dones[0]) == 0, "the episode must not end in this test"
            yield phase, float(rew[0])


def test_blind_motion_reward_charges_sideways_driving(monkeypatch):
    """Switched on, the blind-motion term charges each world its own speed beyond 0.2 m/s where no camera looks,
    judged from the robot's state after the step by the evaluation's numpy blind_motion (a second implementation)."""
    from warpcrowd import rewards
    from warpcrowd.config import RewardConfig
    from warpcrowd.evaluation import blind_motion
    from warpcrowd.sensors import CameraRig
    from warpcrowd.task import WarpCrowdEnv

    env = WarpCrowdEnv(small_cfg(reward=RewardConfig(blind_motion=-1.0)))
    seen = _spy_reward_terms(monkeypatch)
    rig = CameraRig(env.cfg.camera)
    for a1, blind_expected in ((-0.5, True), (0.0, False)):   # heading 90 deg right of the camera, then straight on
        charged = []
        for _ in range(8):
            _, _, dones, _ = env.step(torch.tensor([[1.0, a1, 0.0]] * 4))
            pose, vel = env.robot_pose()
            keep = (dones == 0).numpy()
            speed = torch.linalg.norm(vel[:, :2], dim=-1).numpy()
            moving_blind = blind_motion(vel[:, :2].numpy(), pose[:, 2].numpy(), rig, rewards.BLIND_SAFE_SPEED_MPS)
            expect = -np.where(moving_blind, speed - rewards.BLIND_SAFE_SPEED_MPS, 0.0)
            np.testing.assert_allclose(seen["blind_motion"].numpy()[keep], expect[keep], atol=1e-5)
            charged.append(float(-seen["blind_motion"][torch.from_numpy(keep)].sum()))
        # once up to speed, or once the sideways motion left over from the first phase has died out
        assert (sum(charged[-3:]) > 0.5) == blind_expected, charged


def test_collision_course_reward_reads_the_walkers_velocities(monkeypatch):
    """Switched on, the collision-course term charges each world from the state after the step: the people's
    torso velocities, not only the robot's (against a standing robot the walkers alone close the gap)."""
    from warpcrowd import rewards
    from warpcrowd.config import RewardConfig
    from warpcrowd.task import WarpCrowdEnv
    from warpcrowd.world import PED_FOOTPRINT_RADIUS_M

    env = WarpCrowdEnv(small_cfg(reward=RewardConfig(collision_course=-1.0), peds=12, density=1.6))
    seen = _spy_reward_terms(monkeypatch)
    contact_m = env.cfg.robot.radius_m + PED_FOOTPRINT_RADIUS_M
    charged_standing = 0.0
    for _ in range(30):
        # a0 = -1 commands 0 m/s: the robot stands (up to pushes), only the walkers move
        _, _, dones, _ = env.step(torch.tensor([[-1.0, 0.0, 0.0]] * 4))
        pose, vel = env.robot_pose()
        ped_xy, ped_vel, active = env.pedestrian_state()
        keep = dones == 0
        speed = rewards.collision_course_speed(pose[:, :2], vel[:, :2], ped_xy, ped_vel, active, contact_m)
        torch.testing.assert_close(seen["collision_course"][keep],
                                   -(speed - rewards.APPROACH_SAFE_SPEED_MPS).clamp(min=0.0)[keep])
        frozen = rewards.collision_course_speed(pose[:, :2], vel[:, :2], ped_xy, torch.zeros_like(ped_vel), active,
                                                contact_m)
        assert float((frozen * keep).max()) < 0.3      # a standing robot closes on nobody by itself
        charged_standing += float(-seen["collision_course"][keep].sum())
    assert charged_standing > 0.0                               # walkers heading for the standing robot were charged


def test_progress_reward_sums_to_the_net_progress_and_waiting_costs_nothing(monkeypatch):
    """The progress term on its own (``behind_furthest`` off) pays each step's gain in arc length along the path:
    over forward, backward and standing phases the terms sum to the net progress read from the robot's pose
    (telescoping), and a robot standing behind the furthest point it reached is charged nothing by it (until
    db712c9 the gain was measured from that furthest point; that charge is now the term ``behind_furthest``)."""
    from warpcrowd.config import RewardConfig
    from warpcrowd.task import WarpCrowdEnv

    off = {f: 0.0 for f in ("behind_furthest", "path_deviation", "disturbance", "violation", "goal", "time",
                            "action_rate")}
    env = WarpCrowdEnv(small_cfg(num_envs=1, peds=2, density=0.0, reward=RewardConfig(progress=1.0, **off)),
                       render_depth=False)
    seen = _spy_reward_terms(monkeypatch)
    arc = lambda: float(env._path_progress(env.robot_pose()[0][:, :2])[1][0])  # noqa: E731
    s0, paid, still, furthest = arc(), 0.0, [], 0.0
    for phase, rew in _drive_forward_back_stand(env):
        assert rew == pytest.approx(float(seen["progress"][0]), abs=1e-6)
        paid += rew
        furthest = max(furthest, arc())
        if phase == "stand":
            still.append(rew)
    s_end = arc()
    assert s_end > s0 + 0.3, "the robot must have made net progress"
    assert s_end < furthest - 0.2, "and stand behind the furthest point it reached"
    assert paid == pytest.approx(s_end - s0, abs=1e-5)
    assert still[-6:] == [0.0] * 6, still                         # at rest behind its furthest point


def test_the_default_progress_terms_are_the_reward_before_the_fix(monkeypatch):
    """The default ``reward.behind_furthest = -progress`` (-2.0 against 2.0) keeps the progress reward every shipped
    policy was trained with (before db712c9): each step's two terms must equal that old formula,
    ``2 clamp(s_t - max(0, s_1..s_t-1), -1, 1)``, computed here from the robot's arc lengths alone (forward, back
    and standing phases, so the robot is behind its furthest point for most of the second half, where the two
    forms differ)."""
    from warpcrowd.config import RewardConfig
    from warpcrowd.task import WarpCrowdEnv

    off = {f: 0.0 for f in ("path_deviation", "disturbance", "violation", "goal", "time", "action_rate")}
    env = WarpCrowdEnv(small_cfg(num_envs=1, peds=2, density=0.0, reward=RewardConfig(**off)), render_depth=False)
    seen = _spy_reward_terms(monkeypatch)
    arc = lambda: float(env._path_progress(env.robot_pose()[0][:, :2])[1][0])  # noqa: E731
    record, charged = 0.0, 0.0                 # both arc lengths start at 0 on a reset, as before the fix
    for _, rew in _drive_forward_back_stand(env):
        s = arc()
        old = 2.0 * min(1.0, max(-1.0, s - record))
        assert rew == pytest.approx(old, abs=1e-5)
        assert float(seen["progress"][0] + seen["behind_furthest"][0]) == pytest.approx(old, abs=1e-5)
        charged += float(seen["behind_furthest"][0])
        record = max(record, s)
    assert charged < -2.0, "the robot stood behind its furthest point and was charged for it"


def test_a_trials_depth_noise_does_not_hang_on_the_batches_before_it():
    """Evaluation pairs two methods trial by trial, so a trial's sensor noise must be its own: the first frame of a
    batch of trials is the same after a short batch, after a long one, and as the first batch of a fresh env
    (the noise is drawn from (seed, world, frame number); the frame numbers used to run on across batches)."""
    from warpcrowd.task import WarpCrowdEnv

    trial = dict(layout=np.array([1, 0], np.int32), episode=np.array([3, 5], np.int32),
                 rng_key=np.array([11, 12], np.int64), density=np.array([0.6, 1.0], np.float32))
    before = dict(layout=np.array([0, 2], np.int32), episode=np.array([0, 1], np.int32),
                  rng_key=np.array([7, 8], np.int64), density=np.array([1.0, 0.2], np.float32))
    cfg = small_cfg(num_envs=2, peds=4)
    cfg.camera.dropout_prob = 0.2                       # plenty of dropped pixels: the noise is visible
    first = {}
    for steps_before in (None, 2, 7):
        env = WarpCrowdEnv(cfg)
        if steps_before is not None:
            env.reset_trials(**before)
            for _ in range(steps_before):
                env.step(torch.zeros(2, 3))
        first[steps_before] = env.reset_trials(**trial)["depth"].clone()
    assert torch.equal(first[2], first[None]) and torch.equal(first[7], first[None])
    assert (first[None] == 0).float().mean() > 0.1     # the dropout is in the frame compared


def test_attention_group_marks_the_privileged_people_who_ignore_the_robot():
    """``attention`` (critic only, ``train.critic_sees_attention``) is 1 exactly where the privileged group's
    person, in its order, is an inattentive walker: checked against the world's own flags and torso positions,
    nearest first by a numpy sort, with empty slots (fewer than 8 people) read as 0."""
    from kernels.crowd import FLAG_INATTENTIVE
    from warpcrowd.task import NUM_NEAREST, WarpCrowdEnv

    cfg = small_cfg(num_envs=3, peds=12, density=1.0)
    cfg.crowd.inattentive_fraction = 0.5
    e = WarpCrowdEnv(cfg)
    obs = e.get_observations()
    att, priv = obs["attention"].numpy(), obs["privileged"].numpy()
    assert att.shape == (3, NUM_NEAREST) and set(np.unique(att)) <= {0.0, 1.0}
    pxy, _, active = (t.numpy() for t in e.pedestrian_state())
    pose = e.robot_pose()[0].numpy()
    flags = e.world.ped_flags.numpy()
    for w in range(3):
        dist = np.where(active[w], np.linalg.norm(pxy[w] - pose[w, :2], axis=1), np.inf)
        order = np.argsort(dist)[:NUM_NEAREST]
        expected = np.array([float(np.isfinite(dist[i]) and flags[w, i] & FLAG_INATTENTIVE != 0) for i in order])
        np.testing.assert_array_equal(att[w], expected)
        # the same people as the privileged group: its ranges, nearest first, are these distances
        rng = np.linalg.norm(priv[w, :4 * NUM_NEAREST].reshape(-1, 4)[:, :2], axis=1)
        np.testing.assert_allclose(rng[np.isfinite(dist[order])], dist[order][np.isfinite(dist[order])], atol=1e-4)
    assert att.sum() > 0 and (att == 0).sum() > 0                      # both kinds among these people
    from warpcrowd.mirror import mirror_observations
    assert torch.equal(mirror_observations(obs)["attention"], obs["attention"])


def test_training_log_reports_the_share_of_walkers_who_ignore_the_robot():
    """Episode/inattentive_share: over the finished episodes, the share of their people who walk without reacting
    to the robot, in crowds where it is known by construction (everyone, nobody, and nobody because everyone stands:
    standing is counted first, as evaluation.person_class does); and the task's crowd_class_counts add up."""
    from warpcrowd.task import WarpCrowdEnv

    for standing, inattentive, expected in ((0.0, 1.0, 1.0), (0.0, 0.0, 0.0), (1.0, 1.0, 0.0)):
        cfg = small_cfg(num_envs=2, peds=6, density=1.0)
        cfg.crowd.standing_fraction, cfg.crowd.inattentive_fraction = standing, inattentive
        cfg.task.episode_length_s = 1.0                    # 10 control steps: every world times out standing still
        env = WarpCrowdEnv(cfg, render_depth=False)
        counts = env.crowd_class_counts()
        assert bool((counts["num_people"] > 0).all())
        assert bool((counts["num_standing"] + counts["num_inattentive"] <= counts["num_people"]).all())
        for _ in range(12):
            _, _, dones, _ = env.step(torch.zeros(2, 3))
            if dones.any():
                break
        else:
            raise AssertionError("no episode finished")
        assert float(env._log_cnt["inattentive_share"]) >= 1
        share = float(env._log_sum["inattentive_share"] / env._log_cnt["inattentive_share"])
        assert share == pytest.approx(expected), (standing, inattentive, share)
    # a mixed crowd: the share logged is the finished episodes' own, read before the reset redraws it
    cfg = small_cfg(num_envs=4, peds=12, density=1.0)
    cfg.crowd.standing_fraction, cfg.crowd.inattentive_fraction_range = 0.0, (0.0, 1.0)
    cfg.task.episode_length_s = 1.0
    env = WarpCrowdEnv(cfg, render_depth=False)
    for _ in range(12):
        before = {k: v.clone() for k, v in env.crowd_class_counts().items()}
        _, _, dones, _ = env.step(torch.zeros(4, 3))
        if dones.any():
            break
    d = dones.bool() & (before["num_people"] > 0)
    own = (before["num_inattentive"].float() / before["num_people"].float())[d].mean()
    after = env.crowd_class_counts()
    assert not torch.equal(after["num_inattentive"][d], before["num_inattentive"][d])   # the reset redrew them
    assert float(env._log_sum["inattentive_share"] / env._log_cnt["inattentive_share"]) == pytest.approx(float(own))


def test_expert_actions_label_the_state_observed_and_train_the_actor(tmp_path):
    """``train.imitation_coef`` > 0: every observation carries what dwa at ``train.imitation_margin_m`` commands in
    that state (a separate dwa built on the same env after each step agrees exactly: the labels are not a step
    late), stepping with them drives the robot (dwa's own actions move it toward the goal), one PPO iteration
    logs the imitation loss, and the evaluation's config drops the labels (a training aid)."""
    from warpcrowd.baselines import make_baseline
    from warpcrowd.checkpoint import WarpCrowdRunner
    from warpcrowd.policy import make_runner_cfg
    from warpcrowd.task import WarpCrowdEnv
    from warpcrowd.trained import protocol_base

    cfg = small_cfg(num_envs=3, peds=6, density=0.5)
    cfg.train.imitation_coef, cfg.train.imitation_margin_m = 1.0, 0.3
    e = WarpCrowdEnv(cfg, render_depth=False)
    check = make_baseline("dwa", e, margin_m=0.3)
    obs = e.get_observations()
    goal0 = obs["state"][:, 6].clone()
    for _ in range(8):
        assert torch.equal(obs["expert_actions"], check())
        assert obs["expert_actions"].shape == (3, 3) and bool((obs["expert_actions"].abs() <= 1.0).all())
        obs, _, _, _ = e.step(obs["expert_actions"])
    assert bool((obs["state"][:, 6] < goal0 - 0.2).all())          # each robot came > 0.2 m closer to its goal
    assert "expert_actions" not in WarpCrowdEnv(small_cfg(num_envs=2), render_depth=False).get_observations().keys()
    assert protocol_base(cfg).train.imitation_coef == 0.0 and cfg.train.imitation_coef == 1.0
    cfg.train.num_steps_per_env = 4
    runner = WarpCrowdRunner(e, make_runner_cfg(cfg.train), log_dir=str(tmp_path), device="cpu")
    logged = []
    update = runner.alg.update
    runner.alg.update = lambda: logged.append(update()) or logged[-1]
    runner.learn(1)
    assert logged[0]["imitation_weight"] == 1.0 and np.isfinite(logged[0]["imitation"])
