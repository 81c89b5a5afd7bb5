"""Evaluation protocol, baselines, failure attribution and plots (CPU; a few worlds, short episodes).

What is checked:
1. The trial grid: 40 trials per level at 360, a prefix of the grid is a smaller grid, trial k depends on
   (seed, k) only, replicas share hallway and start across densities.
2. ``train/eval.py --baseline ... --out`` writes every per-trial key and per-bin / per-level summaries,
   prints Table 1, and the same command twice writes the same JSON except ``date`` (bit for bit); the
   plots CLI draws the figures from it.
3. All baselines run and return actions in [-1, 1]; a freshly trained 1-iteration checkpoint evaluates
   through ``--checkpoint``; bad checkpoints raise ``CheckpointError``.
4. ``freeze`` never moves while a standing person is on the path 0.8 m ahead.
5. ``follow`` reaches the goal in an empty hallway within the time limit.
6. Failure attribution on constructed inputs: a leg in the camera's blind zone -> sensing; a seen leg after
   a commanded stop or reversal -> mechanical; else other.
"""

from __future__ import annotations

import glob
import copy
import importlib.util
import json
import math
import os
import subprocess

import numpy as np
import pytest
import torch
import warp as wp

wp.config.log_level = wp.LOG_WARNING

from warpcrowd import evaluation as ev  # noqa: E402
from warpcrowd.baselines import BASELINES, PathGeometry, make_baseline  # noqa: E402
from warpcrowd.checkpoint import CheckpointError  # noqa: E402
from warpcrowd.device import code_digest  # noqa: E402
from warpcrowd.config import CameraConfig, ConfigError, PedestrianBodyConfig, WarpCrowdConfig  # noqa: E402
from warpcrowd.sensors import CameraRig  # noqa: E402
from warpcrowd import trained as trained_mod  # noqa: E402
from warpcrowd.world import PED_FOOTPRINT_RADIUS_M, PedestrianGeometry  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = ["--device", "cpu", "--num_envs", "4", "--max_pedestrians", "8", "--num_layouts", "4", "--no_progress"]
RECORD_KEYS = ("density", "seed", "trial", "layout", "success", "reached_goal", "time_to_goal_s", "peak_force_N",
               "contacts", "time_in_contact_s", "impulse_Ns", "path_length_m", "min_distance_m", "failure_cause",
               "contact", "p95_force_N", "region_force_ratio", "max_simultaneous_contacts", "freezing_rate",
               "path_length_ratio", "intrusion_time_s", "collision_course_time_s", "jerk_rms_mps3", "violation_initiator", "robot_approach_mps",
               "person_approach_mps", "robot_speed_at_violation_mps", "hit_person", "violation_bearing_deg",
               "violation_sector", "cmd_toward_after_seen_mps", "cmd_toward_at_violation_mps")
SUMMARY_KEYS = ("success", "time_mean_s", "time_std_s", "goal_rate", "n", "contact_rate", "failure_causes",
                "freezing_rate_mean", "p95_force_mean_N", "region_force_ratio_max", "jerk_rms_mean_mps3",
                "violation_initiator", "robot_speed_at_violation_mean_mps", "violation_hit_person",
                "violation_sector", "violation_sector_person_initiated", "collision_course_time_mean_s")


def _load_script(name):
    spec = importlib.util.spec_from_file_location(f"_wc_{name}", os.path.join(ROOT, "train", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _make_env(num_envs=4, max_peds=8, episode_length_s=2.0, lane_offset_m=0.0):
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=num_envs, device="cpu")
    cfg.task.lane_offset_m = lane_offset_m
    cfg.crowd.max_pedestrians = max_peds
    cfg.scene.num_layouts = 4
    cfg.scene.layout_seed = 1            # the evaluation hallways (train/eval.py's default)
    cfg.task.episode_length_s = episode_length_s
    cfg.validate()
    return WarpCrowdEnv(cfg)


@pytest.fixture(scope="module")
def small_env():
    return _make_env()


# --------------------------------------------------------------------------------------------- 1. grid


def test_trial_grid_spreads_levels_and_is_a_pure_function_of_seed_and_index():
    g = ev.trial_grid(360, seed=3, num_layouts=16, episodes_per_layout=32)
    counts = {d: sum(1 for s in g if s.density_ppm2 == d) for d in ev.DENSITY_LEVELS_PPM2}
    assert set(counts) == set(ev.DENSITY_LEVELS_PPM2) and set(counts.values()) == {40}
    assert ev.trial_grid(9, 3, 16, 32) == g[:9]
    assert sorted(s.density_ppm2 for s in g[:9]) == list(ev.DENSITY_LEVELS_PPM2)
    assert {ev.density_bin(s.density_ppm2) for s in g[:3]} == set(ev.BINS)      # any 3 trials cover Table 1
    assert ev.trial_grid(360, 4, 16, 32) != g                                    # the seed matters
    for j in range(0, 360, 9):                                                   # paired replicas
        assert len({(s.layout, s.episode) for s in g[j:j + 9]}) == 1
    assert len({s.rng_key for s in g}) == 360 and all(0 <= s.rng_key < 2**31 for s in g)


# -------------------------------------------------------------------------- 2. CLI, JSON, bit for bit


def test_eval_cli_json_table_and_bit_for_bit(tmp_path, capsys):
    evaluate = _load_script("eval")
    out = str(tmp_path / "follow.json")
    argv = ["--baseline", "follow", "--trials", "4", *SMALL, "--episode_length_s", "3", "--out", out]
    assert evaluate.main(argv) == 0
    printed = capsys.readouterr().out
    assert "Table 1" in printed and "11.28 (2.32)" in printed and "16.32 (6.94)" in printed
    with open(out) as f:
        first = json.load(f)
    assert evaluate.main(argv) == 0
    with open(out) as f:
        second = json.load(f)

    trials = first["trials"]
    assert [t["trial"] for t in trials] == [0, 1, 2, 3]
    assert sorted(t["density"] for t in trials) == [0.0, 0.4, 1.0, 1.6]
    for t in trials:
        missing = [k for k in RECORD_KEYS if k not in t]
        assert not missing, missing
        assert t["success"] == (t["peak_force_N"] <= 130.0)
        assert t["path_length_m"] > 0.5                      # follow drives at 0.8 m/s for 3 s
        assert 0.0 <= t["collision_course_time_s"] <= t["episode_time_s"] + 1e-9
    assert [t["collision_course_time_s"] for t in trials if t["density"] == 0.0] == [0.0]   # nobody to meet
    assert sum(t["collision_course_time_s"] for t in trials) > 0.0    # walkers on a course for the robot, 1.6 p/m^2
    assert set(first["summary"]["bins"]) == set(ev.BINS)
    for b in ev.BINS:
        s = first["summary"]["bins"][b]
        assert [k for k in SUMMARY_KEYS if k not in s] == [] and s["n"] >= 1
    assert set(first["summary"]["levels"]) == {"0.0", "0.4", "1.0", "1.6"}
    meta = first["meta"]
    for k in ("command", "date", "device", "versions", "seed", "config", "trial_grid"):
        assert k in meta
    assert meta["device"] == "cpu" and meta["versions"]["warp"] and meta["versions"]["torch"]
    assert meta["card"].startswith("CPU: ")                         # the machine, not only the device
    assert meta["numerics"]["cpu_id"] and meta["numerics"]["torch_num_threads"] >= 1   # what decides the bits
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    assert meta["git_commit"] == (head or None)                     # the code it ran (None outside a clone)
    if head:
        changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "warpcrowd", "kernels",
                                  "scenes_usd", "train"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
        assert meta["git_code_modified"] == bool(changed)
    assert meta["code_sha256"] == code_digest(ROOT)                 # the code from disk, needing no git
    assert first["example_trajectory"]["trial"] == 2 and len(first["example_trajectory"]["robot_xy"]) > 1

    first["meta"].pop("date")
    second["meta"].pop("date")
    assert first == second                                   # bit for bit (JSON floats round-trip exactly)

    from warpcrowd import plots

    assert plots.main([out, out, "--out", str(tmp_path / "plots"), "--labels", "a", "b"]) == 0
    for name in ("success_time_vs_density.png", "force_distribution.png", "trajectory_0.png"):
        p = tmp_path / "plots" / name
        assert p.exists() and p.stat().st_size > 5000


# --------------------------------------------------------------------------- 3. baselines, checkpoints


def test_cpu_id_tells_apart_cpus_of_one_model_name(tmp_path):
    """Two VMs that both say "AMD EPYC" (Zen 3 with AVX2, Zen 5 with AVX-512) differ in family and model."""
    from warpcrowd.device import cpu_id

    block = "processor\t: {p}\nvendor_id\t: AuthenticAMD\ncpu family\t: {f}\nmodel\t\t: {m}\nmodel name\t: AMD EPYC\n"
    zen5 = tmp_path / "zen5"
    zen5.write_text(block.format(p=0, f=26, m=2) + "\n" + block.format(p=1, f=99, m=9))   # the first block counts
    zen3 = tmp_path / "zen3"
    zen3.write_text(block.format(p=0, f=25, m=1))
    assert cpu_id(str(zen5)) == "AuthenticAMD family 26 model 2"
    assert cpu_id(str(zen3)) == "AuthenticAMD family 25 model 1"
    assert cpu_id(str(tmp_path / "none")) not in ("", None)       # no /proc/cpuinfo: the architecture


def test_training_differences_names_the_dynamics_a_checkpoint_did_not_see():
    """eval.py evaluates in the protocol's physics; where that differs from the checkpoint's training config in
    the dynamics sections it says so, key by key (and stays quiet for the crowd and task the protocol sets)."""
    trained = WarpCrowdConfig()
    same = copy.deepcopy(trained)
    same.crowd.density_ppm2 = 1.6                       # the protocol's own business: not a difference
    assert trained_mod.training_differences(trained, same) == []
    assert trained_mod.training_differences(None, same) == []
    other = copy.deepcopy(trained)
    other.physics.xpbd_iterations = 2
    other.robot.mass_kg = 50.0
    assert trained_mod.training_differences(trained, other) == ["physics.xpbd_iterations 4 -> 2",
                                                            "robot.mass_kg 40.0 -> 50.0"]
    behind = copy.deepcopy(trained)                     # trained behind the separation shield, evaluated without it
    behind.shield.enabled = True
    assert trained_mod.training_differences(behind, trained_mod.protocol_base(behind)) == []
    assert trained_mod.training_differences(behind, trained) == ["shield.enabled True -> False"]


def test_protocol_evaluates_without_the_training_randomisation():
    """A checkpoint trained with domain randomisation keeps its robot but is evaluated on the nominal one, and
    the evaluation says so; --set randomization.* turns a factor back on (a list from JSON becomes the range)."""
    from warpcrowd.cli import apply_overrides
    from warpcrowd.config import RandomizationConfig

    trained = WarpCrowdConfig()
    trained.robot.mass_kg = 50.0
    trained.randomization = RandomizationConfig(robot_mass_scale=(0.8, 1.25), action_latency_prob=0.2)
    base = trained_mod.protocol_base(trained)
    assert base.robot.mass_kg == 50.0 and not base.randomization.enabled
    assert trained.randomization.enabled                                 # the checkpoint's config untouched
    assert trained_mod.protocol_base(None) is None
    assert trained_mod.training_differences(trained, base) == [
        "randomization.robot_mass_scale (0.8, 1.25) -> (1.0, 1.0)", "randomization.action_latency_prob 0.2 -> 0.0"]
    apply_overrides(base, ["randomization.traction_scale=[0.5, 1]"])
    assert base.randomization.traction_scale == (0.5, 1.0)


def test_protocol_evaluates_in_its_own_crowd_not_the_training_one():
    """Found in the nineteenth session: a checkpoint trained among 30 % inattentive walkers, or in mixed traffic,
    was evaluated in that crowd and paired trial by trial with methods tested in the default one. The protocol's
    crowd is now the evaluation's; the crowd trained in is said (not its density, the protocol's levels), and
    --set crowd.* still picks another."""
    from warpcrowd.cli import apply_overrides
    from warpcrowd.config import CrowdConfig

    trained = WarpCrowdConfig()
    trained.crowd.inattentive_fraction = 0.3
    trained.crowd.traffic_side = "random"
    trained.crowd.density_range_ppm2 = (0.0, 1.6)                        # a curriculum: not a difference
    trained.robot.heading_follows_motion = True                          # the policy's robot is kept
    base = trained_mod.protocol_base(trained)
    assert base.crowd == CrowdConfig() and base.robot.heading_follows_motion
    assert trained.crowd.traffic_side == "random"                        # the checkpoint's config untouched
    assert trained_mod.training_differences(trained, base) == []         # the dynamics are the same
    assert trained_mod.training_differences(trained, base, ("crowd",)) == [
        "crowd.inattentive_fraction 0.3 -> 0.2", "crowd.traffic_side 'random' -> 'right'"]
    apply_overrides(base, ["crowd.traffic_side=left"])
    assert base.crowd.left_traffic_prob == 1.0


def test_all_baselines_run(small_env):
    env = small_env
    specs = ev.trial_grid(4, 0, len(env.layouts), env.episodes.episodes_per_layout)
    for name in BASELINES:
        policy = make_baseline(name, env)
        a = policy(env.get_observations())
        assert a.shape == (4, 3) and bool((a.abs() <= 1.0).all()) and bool(torch.isfinite(a).all())
        out = ev.evaluate(env, policy, specs, progress=False)
        assert [r["trial"] for r in out["trials"]] == [0, 1, 2, 3]
        assert all(r["episode_time_s"] > 0 for r in out["trials"])
    with pytest.raises(ValueError, match="unknown baseline"):
        make_baseline("teleport", env)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")   # torch.jit.script / save in torch 2.13
def test_checkpoint_from_a_one_iteration_run_evaluates(tmp_path, small_env):
    run = _load_script("run")
    log_dir = str(tmp_path / "run")
    assert run.main(["--num_envs", "4", "--device", "cpu", "--max_iterations", "1", "--max_pedestrians", "8",
                     "--num_layouts", "4", "--num_steps_per_env", "4", "--log_dir", log_dir, "--no_export"]) == 0
    ckpt = sorted(glob.glob(os.path.join(log_dir, "model_*.pt")))[-1]

    policy = ev.load_policy(ckpt, small_env)
    a = policy(small_env.get_observations())
    assert a.shape == (4, 3) and not a.requires_grad
    assert torch.equal(a, policy(small_env.get_observations()))              # deterministic

    # an exported TorchScript file (as export_policy writes it, without the slow ONNX half) gives the same
    from warpcrowd.policy import actor_io

    jit = torch.jit.script(policy.actor.eval().as_jit())
    jit_path = str(tmp_path / "policy.pt")
    torch.jit.save(jit, jit_path, _extra_files={"warpcrowd_io.json": json.dumps(actor_io(policy.actor))})
    assert torch.allclose(ev.load_policy(jit_path, small_env)(small_env.get_observations()), a, atol=1e-5)

    evaluate = _load_script("eval")
    # an export records the run's config (export_policy(trained_cfg=...)): eval.py of the file evaluates it on
    # the robot it was trained for; an export without one gets the defaults
    assert trained_mod.checkpoint_cfg(jit_path) is None
    tied = trained_mod.checkpoint_cfg(ckpt).to_dict()
    tied["robot"]["heading_follows_motion"] = True
    io = dict(actor_io(policy.actor), warpcrowd_cfg=tied)
    torch.jit.save(jit, jit_path, _extra_files={"warpcrowd_io.json": json.dumps(io)})
    assert ev.exported_io(jit_path)["warpcrowd_cfg"]["robot"]["heading_follows_motion"] is True
    assert trained_mod.checkpoint_cfg(jit_path).robot.heading_follows_motion is True
    assert trained_mod.checkpoint_cfg(ckpt).robot.heading_follows_motion is False
    out = str(tmp_path / "ckpt.json")
    assert evaluate.main(["--checkpoint", ckpt, "--trials", "4", *SMALL, "--episode_length_s", "2", "--out", out]) == 0
    with open(out) as f:
        res = json.load(f)
    assert len(res["trials"]) == 4 and res["meta"]["checkpoint_sha256"]
    assert res["meta"]["differs_from_training"] == []                    # trained and evaluated alike
    assert all(k in res["trials"][0] for k in RECORD_KEYS)

    # the same weights, stored as trained in mixed traffic among more inattentive walkers: evaluated in the
    # protocol's crowd all the same (every trial right-hand traffic), and the file says what differs
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    state["infos"]["warpcrowd_cfg"]["crowd"].update(inattentive_fraction=0.3, traffic_side="random")
    other_crowd = str(tmp_path / "other_crowd.pt")
    torch.save(state, other_crowd)
    out = str(tmp_path / "other_crowd.json")
    assert evaluate.main(["--checkpoint", other_crowd, "--trials", "4", *SMALL, "--episode_length_s", "2",
                          "--out", out]) == 0
    with open(out) as f:
        res = json.load(f)
    assert res["meta"]["config"]["crowd"]["inattentive_fraction"] == 0.2
    assert {t["traffic_side"] for t in res["trials"]} == {"right"}
    assert res["meta"]["differs_from_training"] == ["crowd.inattentive_fraction 0.3 -> 0.2",
                                                    "crowd.traffic_side 'random' -> 'right'"]

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt"):
        ev.load_policy(str(bad), small_env)
    with pytest.raises(CheckpointError, match="not found"):
        ev.load_policy(str(tmp_path / "missing.pt"), small_env)


# ------------------------------------------------------------------------------------------ 4. freeze


def _place_standing_person(env, world, slot, xy):
    """Move pedestrian ``slot`` of ``world`` (active) to ``xy``, standing still, inattentive, anchored there."""
    pc = env.cfg.pedestrian
    fb = int(env.world.ped_first_body.numpy()[world, slot])
    for state in (env.world.state_0, env.world.state_1):
        q = wp.to_torch(state.body_q)
        qd = wp.to_torch(state.body_qd)
        q[fb:fb + 3, 3:] = torch.tensor([0.0, 0.0, 0.0, 1.0])
        q[fb, :3] = torch.tensor([xy[0], xy[1], pc.hip_height_m])
        q[fb + 1, :3] = torch.tensor([xy[0], xy[1] - pc.hip_offset_m, pc.hip_height_m])
        q[fb + 2, :3] = torch.tensor([xy[0], xy[1] + pc.hip_offset_m, pc.hip_height_m])
        qd[fb:fb + 3] = 0.0
    wp.to_torch(env.world.ped_flags)[world, slot] = 3          # FLAG_STANDING | FLAG_INATTENTIVE
    wp.to_torch(env.world.ped_goal)[world, slot] = torch.tensor(xy)


def test_freeze_never_moves_while_a_person_stands_in_front(small_env):
    env = small_env
    N = env.num_envs
    lay = np.array([1, 1, 2, 3], np.int32)
    epi = np.array([0, 1, 0, 0], np.int32)
    one = 1.0 / float(env.world.layout_free_area_host[1])      # round(rho * area) = 1 person in world 0
    env.reset_trials(lay, epi, np.arange(N, dtype=np.int32) + 7, np.array([one, 0.0, 0.0, 0.0], np.float32))
    assert int(env.world.world_num_peds.numpy()[0]) == 1
    geom = PathGeometry(env)
    rows = geom.rows()
    pose, _ = env.robot_pose()
    s0, _ = geom.project(pose[:, :2], rows)
    ahead = geom.point_at(rows, (s0 + 0.8)[:, None])[0, 0]     # on the path, 0.8 m ahead (centre to centre)
    _place_standing_person(env, 0, 0, (float(ahead[0]), float(ahead[1])))
    policy = make_baseline("freeze", env)
    start = pose[0, :2].clone()
    max_speed = 0.0
    with torch.no_grad():
        for _ in range(15):
            actions = policy(env.get_observations())
            assert float(actions[0, 0]) == -1.0                # commanded speed 0
            _, _, dones, _ = env.step(actions)
            assert not bool(dones[0])
            pose, vel = env.robot_pose()
            max_speed = max(max_speed, float(torch.linalg.norm(vel[0, :2])))
    assert max_speed < 0.02, max_speed
    assert float(torch.linalg.norm(pose[0, :2] - start)) < 0.02
    # the empty worlds beside it do drive
    assert float(torch.linalg.norm(vel[1, :2])) > 0.5


# ------------------------------------------------------------------------------------------ 4b. dwa


def test_dwa_rollout_is_the_acceleration_limited_ramp(small_env):
    """From rest to 1.2 m/s at 1.5 m/s^2: x = a t^2 / 2 until t = 0.8 s, then 0.48 m + 1.2 (t - 0.8)."""
    dwa = make_baseline("dwa", small_env)
    xy, v = torch.zeros(1, 2), torch.zeros(1, 2)
    vc = torch.tensor([[[1.2, 0.0], [0.0, 0.0]]])
    traj = dwa.rollout(xy, v, vc)                                   # (1, 2, T, 2)
    t = dwa.t
    expect = torch.where(t <= 0.8, 0.75 * t * t, 0.48 + 1.2 * (t - 0.8))
    assert torch.allclose(traj[0, 0, :, 0], expect, atol=1e-5) and torch.all(traj[0, 0, :, 1].abs() < 1e-6)
    assert torch.all(traj[0, 1] == 0)                               # standing still stays put
    # moving at 1 m/s along y and told to stop: v^2 / (2 a) = 1 / 3 m, then rest
    traj = dwa.rollout(xy, torch.tensor([[0.0, 1.0]]), torch.zeros(1, 1, 2))
    assert float(traj[0, 0, -1, 1]) == pytest.approx(1.0 / 3.0, abs=1e-5)


def test_dwa_drives_at_top_speed_when_alone_and_leaves_the_line_of_an_oncoming_walker(small_env, monkeypatch):
    env = small_env
    dwa = make_baseline("dwa", env)
    pose, vel, heading, _ = dwa.target()
    N = env.num_envs
    P = 2
    e = torch.stack([torch.cos(heading), torch.sin(heading)], -1)
    ped_xy = torch.zeros(N, P, 2)
    ped_v = torch.zeros(N, P, 2)
    nobody = torch.zeros(N, P, dtype=torch.bool)
    monkeypatch.setattr(env, "pedestrian_state", lambda: (ped_xy, ped_v, nobody))
    pose0 = pose.clone()
    a = dwa()
    speed = (a[:, 0] + 1.0) / 2.0 * dwa.v_max
    # alone: top speed along the pursuit heading (unless a wall is within reach of the rollout)
    assert float(speed.max()) == pytest.approx(dwa.v_max, abs=1e-5)
    # a walker 2.5 m ahead on that line, walking at 1.34 m/s straight at the robot (1.5 s to contact if the
    # robot stood still: time enough to step aside at 1.5 m/s^2; from 1.2 m it would not be)
    ped_xy[:, 0] = pose0[:, :2] + 2.5 * e
    ped_v[:, 0] = -1.34 * e
    someone = nobody.clone()
    someone[:, 0] = True
    monkeypatch.setattr(env, "pedestrian_state", lambda: (ped_xy, ped_v, someone))
    a = dwa()
    speed = (a[:, 0] + 1.0) / 2.0 * dwa.v_max
    theta = pose0[:, 2] + math.pi * a[:, 1]
    chosen = torch.stack([speed * torch.cos(theta), speed * torch.sin(theta)], -1)[:, None, :]
    straight = (dwa.v_max * e)[:, None, :]

    def min_gap(vc):
        traj = dwa.rollout(pose0[:, :2], vel[:, :2], vc)[:, 0]          # (N, T, 2)
        p = ped_xy[:, 0, None, :] + ped_v[:, 0, None, :] * dwa.t[None, :, None]
        return (torch.linalg.norm(traj - p, dim=-1) - dwa.robot_radius - PED_FOOTPRINT_RADIUS_M).amin(-1)

    assert torch.all(min_gap(straight) < 0.0)                        # driving on would hit the walker
    assert torch.all(min_gap(chosen) > 0.0)                          # what it chose passes the walker


def test_dwa_oracle_keeps_its_wider_clearance_only_for_who_ignores_the_robot(small_env, monkeypatch):
    """``inattentive_margin_m``: a person standing 0.6 m (rim to footprint) beside the robot's straight line is
    outside dwa's 0.4 m clearance. Told that this person ignores the robot and given 1.0 m for such people, the
    oracle passes them wider than plain dwa does; told nobody ignores it, it commands exactly what plain dwa does."""
    env = small_env
    plain = make_baseline("dwa", env)
    oracle = make_baseline("dwa", env, inattentive_margin_m=1.0)
    pose, vel, heading, _ = plain.target()
    N = env.num_envs
    e = torch.stack([torch.cos(heading), torch.sin(heading)], -1)
    side = torch.stack([-e[:, 1], e[:, 0]], -1)
    ped_xy = torch.zeros(N, 1, 2)
    ped_xy[:, 0] = pose[:, :2] + 1.2 * e + (0.6 + plain.robot_radius + PED_FOOTPRINT_RADIUS_M) * side
    ped_v = torch.zeros(N, 1, 2)
    someone = torch.ones(N, 1, dtype=torch.bool)
    monkeypatch.setattr(env, "pedestrian_state", lambda: (ped_xy, ped_v, someone))

    def passing_gap(a):                     # the chosen command's closest pass of that person over the horizon
        speed = (a[:, 0] + 1.0) / 2.0 * plain.v_max
        theta = pose[:, 2] + math.pi * a[:, 1]
        vc = torch.stack([speed * torch.cos(theta), speed * torch.sin(theta)], -1)[:, None, :]
        traj = plain.rollout(pose[:, :2], vel[:, :2], vc)[:, 0]
        return (torch.linalg.norm(traj - ped_xy[:, 0, None, :], dim=-1)
                - plain.robot_radius - PED_FOOTPRINT_RADIUS_M).amin(-1)

    a_plain = plain()
    monkeypatch.setattr(oracle, "ignores_robot", lambda: torch.zeros(N, 1, dtype=torch.bool))
    assert torch.equal(oracle(), a_plain)
    monkeypatch.setattr(oracle, "ignores_robot", lambda: torch.ones(N, 1, dtype=torch.bool))
    # in the worlds where no wall is within the rollout's reach (plain dwa drives straight at top speed; a wall
    # near the line leaves fewer ways around, and there the wider berth can tip the choice elsewhere)
    free = (a_plain[:, 0] + 1.0) / 2.0 * plain.v_max > plain.v_max - 1e-3
    assert bool(free.any())
    assert torch.all(passing_gap(oracle())[free] > passing_gap(a_plain)[free] + 0.05)
    with pytest.raises(ValueError, match="inattentive_margin_m=0 outside the allowed range"):
        make_baseline("dwa", env, inattentive_margin_m=0)


def test_baseline_parameters_are_checked(small_env):
    with pytest.raises(ValueError, match="margin_m=-1 outside the allowed range"):
        make_baseline("dwa", small_env, margin_m=-1)
    with pytest.raises(ValueError, match="no parameter 'margin'.*margin_m"):
        make_baseline("dwa", small_env, margin=0.5)
    with pytest.raises(ValueError, match="speeds_mps=2.0 outside"):
        make_baseline("dwa", small_env, speeds_mps=[0.5, 2.0])
    assert make_baseline("follow", small_env, cruise_speed_mps=0.5).cruise == 0.5
    evaluate = _load_script("eval")
    assert evaluate.parse_baseline_params("dwa", ["margin_m=0.6", "speeds_mps=[0.3,0.6]"]) == {
        "margin_m": 0.6, "speeds_mps": [0.3, 0.6]}
    for args, msg in (((None, ["margin_m=1"]), "needs --baseline"), (("dwa", ["margin_m"]), "KEY=VALUE"),
                      (("dwa", ["wings=2"]), "no such parameter"), (("dwa", ["margin_m=wide"]), "not JSON")):
        with pytest.raises(ConfigError, match=msg):
            evaluate.parse_baseline_params(*args)
    with pytest.raises(ConfigError, match="--mirror needs --checkpoint"):
        evaluate.main(["--baseline", "follow", "--mirror", "--trials", "9"])


# ------------------------------------------------------------------------------------------ 5. follow


def test_a_blown_up_trial_fails_and_a_violation_at_the_goal_is_no_goal():
    """Two outcomes the bookkeeping must not hand out: a trial whose physics the NaN guard reset is not a success
    (nor a time-out or a goal), and one that exceeds 130 N on the step it reaches the goal has not reached it
    (the env scores that step as a violation; until 2026-12-24 the records called both a success / a goal)."""
    env = _make_env(num_envs=2, max_peds=1, episode_length_s=15.0)
    specs = [ev.TrialSpec(0, 0.0, 0, 0, 11), ev.TrialSpec(1, 0.0, 1, 3, 12)]
    world, radius = env.world, env.cfg.task.goal_radius_m
    peak, orig, count = wp.to_torch(world.peak_force_N), world.simulate, [0]

    def simulate():
        count[0] += 1
        if count[0] == 5:                                       # world 0's robot blows up in its 5th step
            wp.to_torch(world.state_0.body_q)[env._robot_body_idx[0], 0] = float("nan")
        orig()
        _, _, _, path, n = env._path_progress(env.robot_pose()[0][:, :2])
        goal = path[1, n[1] - 1]
        if torch.linalg.norm(env.robot_pose()[0][1, :2] - goal) < radius:
            peak[1] = 500.0                                     # world 1 hits someone as it arrives
    world.simulate = simulate
    blown, late = ev.evaluate(env, make_baseline("follow", env), specs, progress=False)["trials"]
    assert blown["physics_blowup"] and not blown["success"] and not blown["timeout"] and not blown["reached_goal"]
    assert late["violation"] and not late["success"] and not late["reached_goal"] and late["time_to_goal_s"] is None
    summary = ev.summarize([blown, late])
    assert summary["success"] == 0.0 and summary["goal_rate"] == 0.0 and summary["physics_blowups"] == 1


def test_follow_reaches_the_goal_in_an_empty_hallway():
    env = _make_env(num_envs=2, max_peds=1, episode_length_s=15.0)
    specs = [ev.TrialSpec(0, 0.0, 0, 0, 11), ev.TrialSpec(1, 0.0, 1, 3, 12)]
    recs = ev.evaluate(env, make_baseline("follow", env), specs, progress=False)["trials"]
    for r in recs:
        assert r["reached_goal"] and r["success"] and not r["timeout"], r
        assert r["time_to_goal_s"] < 15.0
        assert 0.95 < r["path_length_ratio"] < 1.1, r["path_length_ratio"]
        assert r["contacts"] == 0 and r["min_distance_m"] is None
        # cruise 0.8 m/s: the time is about the reference length / 0.8 plus the start-up
        assert r["time_to_goal_s"] == pytest.approx(r["astar_reference_m"] / 0.8 + 0.3, abs=1.0)
        assert r["shield_rate"] is None and r["collision_course_time_s"] == 0.0
        assert r["blind_motion_rate"] < 0.05             # the follower drives where its camera looks
        # ... and along the path
        assert abs(r["look_minus_motion_deg"]) < 5.0 and abs(r["motion_minus_path_deg"]) < 10.0
        # ... on it (the default crowd keeps right, so the side toward it is the right: minus the left offset)
        assert abs(r["path_offset_m"]) < 0.1 and r["offset_to_traffic_side_m"] == -r["path_offset_m"]


def test_lane_offset_moves_the_robots_path_to_the_crowds_side_and_follow_keeps_it():
    """task.lane_offset_m=0.3 moves the path the robot is given 0.3 m right of the A* path (left where the crowd
    keeps left): the path follower, steering on it, reaches the goal, and the evaluation's own path_offset_m,
    computed from the robot's positions against the A* path, reads the 0.3 m back."""
    env = _make_env(num_envs=2, max_peds=1, episode_length_s=15.0, lane_offset_m=0.3)
    specs = [ev.TrialSpec(0, 0.0, 0, 0, 11), ev.TrialSpec(1, 0.0, 1, 3, 12)]
    for side, sign in (("right", -1.0), ("left", 1.0)):
        env.cfg.crowd.traffic_side = side
        recs = ev.evaluate(env, make_baseline("follow", env), specs, progress=False)["trials"]
        for r in recs:
            assert r["reached_goal"] and r["traffic_side"] == side, r
            assert r["path_offset_m"] == pytest.approx(0.3 * sign, abs=0.1), r["path_offset_m"]
            assert r["offset_to_traffic_side_m"] == pytest.approx(0.3, abs=0.1)
        # every point of the moved path (what the waypoints, the goal and the progress are read from) lies 0.3 m
        # from its A* point, on the crowd's side of the A* path (less than 0.3 m from it at a bend's vertex)
        geom = env.path_geometry
        rows = geom.rows()
        moved, astar = geom.world_paths(rows), geom.paths[rows]
        np.testing.assert_allclose(torch.linalg.norm(moved - astar, dim=-1).numpy(), 0.3, atol=1e-5)
        off = ev.path_offset_m(moved[0, :int(geom.path_len[rows[0]])].numpy(),
                               astar[0, :int(geom.path_len[rows[0]])].numpy())
        assert (off * sign > 0.15).all() and (np.abs(off) < 0.3 + 1e-4).all(), off
    with pytest.raises(ConfigError, match=r"task.lane_offset_m.*0.6"):
        cfg = WarpCrowdConfig()
        cfg.task.lane_offset_m = 0.9
        cfg.validate()


def test_training_log_reports_the_side_of_the_astar_path_the_robot_keeps():
    """The task logs Episode/offset_to_traffic_side_m: the mean over each finished episode's moving steps of the
    robot's offset from its A* path, toward the side the crowd keeps. The path follower on a path moved 0.3 m to
    that side reads about +0.3 in either crowd (the moved path, not the A* one, would read 0; a side taken from the
    A* path's left would read -0.3 in one of them). The device offset is evaluation.path_offset_m's."""
    env = _make_env(num_envs=2, max_peds=1, episode_length_s=15.0, lane_offset_m=0.3)
    geom = env.path_geometry
    gen = torch.Generator().manual_seed(0)
    for row in (0, 7):                                # a second implementation: the host one on the same paths
        rows = torch.full((64,), row, dtype=torch.long)
        path = geom.paths[row, :int(geom.path_len[row])]
        xy = path[torch.randint(len(path), (64,), generator=gen)] + 0.8 * (torch.rand(64, 2, generator=gen) - 0.5)
        np.testing.assert_allclose(geom.astar_offset_m(xy, rows).numpy(),
                                   ev.path_offset_m(xy.numpy(), path.numpy()), atol=1e-5)
    trials = (np.array([0, 1]), np.array([0, 3]), np.array([11, 12]), np.zeros(2, np.float32))
    for side in ("right", "left"):
        env.cfg.crowd.traffic_side = side
        policy = make_baseline("follow", env)
        obs = env.reset_trials(*trials)
        for _ in range(150):
            obs, _, dones, extras = env.step(policy(obs))
            if dones.any():                           # the first finished episodes: in this step's flush or pending
                log = extras["log"]
                value = float(log["offset_to_traffic_side_m"]) if log else float(
                    env._log_sum["offset_to_traffic_side_m"] / env._log_cnt["offset_to_traffic_side_m"])
                break
        else:
            raise AssertionError("no episode finished")
        assert env.last_reached.any()
        assert value == pytest.approx(0.3, abs=0.1), (side, value)


def test_path_tolerance_sets_where_the_path_deviation_cost_starts_in_the_task():
    """The task's step charges reward.path_deviation on the distance from the path it gives the robot beyond
    task.path_tolerance_m: a robot that starts on the A* path, 0.3 m from its moved path, pays nothing with the
    default 0.5 m band and 0.1 per metre of the whole distance with none."""
    env = _make_env(num_envs=2, max_peds=1, episode_length_s=15.0, lane_offset_m=0.3)
    trials = (np.array([0, 1]), np.array([0, 3]), np.array([11, 12]), np.zeros(2, np.float32))
    charged = {}
    for tol in (0.5, 0.0):
        env.cfg.task.path_tolerance_m = tol
        env.reset_trials(*trials)
        start = env._path_progress(env.robot_pose()[0][:, :2])[2]
        assert (start > 0.25).all(), start        # the start lies on the A* path, not on the moved one
        before = env._reward_sum["path_deviation"].clone()
        env.step(torch.zeros(2, 3))
        dist = env._path_progress(env.robot_pose()[0][:, :2])[2]
        charged[tol] = float(env._reward_sum["path_deviation"] - before)
        assert charged[tol] == pytest.approx(float((-0.1 * (dist - tol).clamp(min=0.0)).mean()), abs=1e-6)
    assert charged[0.5] == 0.0 and charged[0.0] < -0.025, charged


def test_shielded_follow_still_arrives_in_an_empty_hallway_and_reports_its_shield_rate():
    """The separation shield only ever scales the command down: behind it the follower reaches the same goals
    no sooner, and each trial reports the share of its steps the shield scaled."""
    from warpcrowd.task import WarpCrowdEnv

    specs = [ev.TrialSpec(0, 0.0, 0, 0, 11), ev.TrialSpec(1, 0.0, 1, 3, 12)]
    plain_env = _make_env(num_envs=2, max_peds=1, episode_length_s=15.0)
    plain = ev.evaluate(plain_env, make_baseline("follow", plain_env), specs, progress=False)["trials"]
    cfg = WarpCrowdConfig(num_envs=2, device="cpu")
    cfg.crowd.max_pedestrians, cfg.scene.num_layouts, cfg.scene.layout_seed = 1, 4, 1
    cfg.task.episode_length_s = 15.0
    cfg.shield.enabled = True
    cfg.validate()
    env = WarpCrowdEnv(cfg)
    out = ev.evaluate(env, make_baseline("follow", env), specs, progress=False)
    for r, p in zip(out["trials"], plain):
        assert r["reached_goal"] and r["success"], r
        assert r["time_to_goal_s"] >= p["time_to_goal_s"] - 1e-6
        assert 0.0 <= r["shield_rate"] <= 1.0
    assert ev.summarize(out["trials"])["shield_rate_mean"] == pytest.approx(
        np.mean([r["shield_rate"] for r in out["trials"]]))


# ------------------------------------------------------------------------------ 6. failure attribution


@pytest.fixture(scope="module")
def rig_geom():
    return CameraRig(CameraConfig()), PedestrianGeometry.from_config(PedestrianBodyConfig())


def _person(x, y, hip=0.9, hip_offset=0.1):
    """(3, 7) upright body transforms of a person whose torso stands at (x, y)."""
    q = np.zeros((3, 7))
    q[:, 6] = 1.0
    q[0, :3] = (x, y, hip)
    q[1, :3] = (x, y - hip_offset, hip)
    q[2, :3] = (x, y + hip_offset, hip)
    return q


def test_visibility_of_body_parts(rig_geom):
    rig, geom = rig_geom
    near = _person(0.45, 0.0)                  # shins 0.08 m from the rim: below the lowest ray
    far = _person(1.0, 0.0)                    # 0.6 m ahead of the rim: in view
    for part in (1, 2):
        assert not ev.points_in_camera_view(ev.part_sample_points(near[part], part, geom, 0.5), (0, 0, 0), rig).any()
        assert ev.points_in_camera_view(ev.part_sample_points(far[part], part, geom, 0.5), (0, 0, 0), rig).any()
    # behind the robot nobody is seen; a rear camera sees them
    behind = _person(-1.0, 0.0)
    assert not ev.points_in_camera_view(ev.part_sample_points(behind[1], 1, geom, 0.5), (0, 0, 0), rig).any()
    rear = CameraRig(CameraConfig(extra_cameras=["rear"]))
    assert ev.points_in_camera_view(ev.part_sample_points(behind[1], 1, geom, 0.5), (0, 0, 0), rear).any()
    # the pose matters: turning the robot by 180 deg brings the person into view
    assert ev.points_in_camera_view(ev.part_sample_points(behind[1], 1, geom, 0.5), (0, 0, math.pi), rig).any()
    pts = ev.part_sample_points(near[1], 1, geom, 0.5)
    assert pts[:, 2].min() >= 0.0 - 1e-9 and pts[:, 2].max() <= 0.5 + 1e-9   # only the robot's height slab


def test_blind_motion_is_moving_outside_every_cameras_horizontal_view():
    yaw = 0.3                                              # the robot's heading in the world
    rel = np.radians([0.0, 43.0, 44.0, -44.0, 180.0, 180.0])   # motion relative to it; hfov / 2 = 43.5 deg
    speed = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.1])             # the last one too slow to count
    vel = np.stack([np.cos(yaw + rel), np.sin(yaw + rel)], -1) * speed[:, None]
    front = ev.blind_motion(vel, np.full(6, yaw), CameraRig(CameraConfig()))
    assert front.tolist() == [False, False, True, True, True, False]
    rear = ev.blind_motion(vel, np.full(6, yaw), CameraRig(CameraConfig(extra_cameras=["rear"])))
    assert rear.tolist() == [False, False, True, True, False, False]


def test_look_angles_against_motion_and_path_on_constructed_inputs():
    """An L-shaped path (east 2 m, then north): a robot moving east with its camera 30 deg left of that, then
    north-east while the path runs north; angles counter-clockwise positive, medians over moving steps."""
    path = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    xy = np.array([[0.5, 0.1], [1.5, -0.1], [2.1, 1.0], [1.9, 1.5], [2.0, 1.8]])
    tangent = ev.path_tangent_rad(xy, path)
    np.testing.assert_allclose(tangent, np.radians([0, 0, 90, 90, 90]), atol=1e-9)
    east, north_east = np.array([1.0, 0.0]), np.array([1.0, 1.0]) / math.sqrt(2)
    vel = np.stack([east, east, north_east, north_east, north_east * 0.1])     # the last one too slow to count
    yaw = np.radians([30.0, 30.0, 75.0, 75.0, 0.0])                           # the robot's (front camera's) heading
    got = ev.look_angles_deg(vel, yaw, tangent, CameraRig(CameraConfig()))
    # moving steps: look - motion = 30, 30, 30, 30; look - path = 30, 30, -15, -15; motion - path = 0, 0, -45, -45
    assert got["look_minus_motion"] == pytest.approx(30.0)
    assert got["look_minus_path"] == pytest.approx(7.5)
    assert got["motion_minus_path"] == pytest.approx(-22.5)
    # wrapped to (-180, 180]: a camera at 170 deg looking at motion at -170 deg is 20 deg to its right (-20)
    w = ev.look_angles_deg(np.array([[math.cos(math.radians(-170)), math.sin(math.radians(-170))]]),
                           np.radians([170.0]), np.zeros(1), CameraRig(CameraConfig()))
    assert w["look_minus_motion"] == pytest.approx(-20.0)
    assert ev.look_angles_deg(vel * 0.0, yaw, tangent, CameraRig(CameraConfig()))["look_minus_motion"] is None


def test_path_offset_is_signed_left_of_the_path_on_constructed_inputs():
    """The same L-shaped path: east of the corner left is +y, north of it left is -x; the summary counts the
    trials that kept to the crowd's side (right-hand traffic: a negative, rightward offset)."""
    path = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    xy = np.array([[0.5, 0.1], [1.5, -0.2], [2.3, 1.0], [1.6, 1.5], [2.0, 1.8]])
    np.testing.assert_allclose(ev.path_offset_m(xy, path), [0.1, -0.2, -0.3, 0.4, 0.0], atol=1e-12)
    np.testing.assert_allclose(ev.path_offset_m(xy, path[::-1]), [-0.1, 0.2, 0.3, -0.4, 0.0], atol=1e-12)
    assert ev.path_offset_m(xy, path[:1]).tolist() == [0.0] * 5      # no path: no offset
    base = {"success": True, "reached_goal": True, "time_to_goal_s": 5.0, "timeout": False, "violation": False,
            "physics_blowup": False, "contact": False, "contacts": 0, "time_in_contact_s": 0.0,
            "peak_force_N": 0.0, "p95_force_N": None, "impulse_Ns": 0.0, "max_simultaneous_contacts": 0,
            "region_force_ratio": dict.fromkeys(ev.REGION_NAMES, 0.0), "freezing_rate": 0.0,
            "path_length_ratio": 1.0, "min_distance_m": None, "intrusion_time_s": 0.0, "jerk_rms_mps3": None,
            "num_pedestrians": 0, "density_effective_ppm2": 0.0}
    sides = [(-0.3, 0.3), (-0.1, 0.1), (0.2, -0.2), (None, None)]
    summ = ev.summarize([{**base, "path_offset_m": a, "offset_to_traffic_side_m": b} for a, b in sides])
    assert summ["path_offset_median_m"] == pytest.approx(-0.1)
    assert summ["offset_to_traffic_side_median_m"] == pytest.approx(0.1)
    assert summ["keeps_traffic_side_rate"] == pytest.approx(2 / 3)


def test_hit_part_picks_the_leg_nearest_the_robot(rig_geom):
    _, geom = rig_geom
    q = _person(0.4, 0.3)                      # left leg (part 2, y + 0.1) is farther from the robot axis
    assert ev.hit_part(0, q, (0.0, 0.0), geom, 0.5) == 1
    assert ev.hit_part(1, _person(0.4, -0.3), (0.0, 0.0), geom, 0.5) == 2
    assert ev.hit_part(3, q, (0.0, 0.0), geom, 0.5) == 0   # abdomen: the torso


def test_failure_attribution_on_constructed_inputs(rig_geom):
    rig, geom = rig_geom
    cruise = np.tile([[0.8, 0.0]], (10, 1))
    stop = cruise.copy()
    stop[6:] = 0.0                              # v_d = 0 for the last 0.4 s
    reverse = cruise.copy()
    reverse[8:] = [-0.5, 0.1]                   # 169 deg from the velocity
    vel = np.tile([[0.8, 0.0]], (10, 1))
    common = dict(robot_pose_before=(0.0, 0.0, 0.0), robot_xy_at=(0.0, 0.0), rig=rig, geom=geom,
                  robot_height_m=0.5, max_speed_mps=1.2)

    def cause(person, cmd, region=0):
        return ev.attribute_failure(region=region, ped_q_before=person, ped_q_at=person, cmd_window=cmd,
                                    vel_window=vel, **common)

    blind, seen = _person(0.45, 0.0), _person(1.0, 0.0)
    r = cause(blind, cruise)
    assert r["cause"] == "sensing" and r["part"] == "leg" and not r["part_seen"]
    assert cause(blind, stop)["cause"] == "sensing"           # sensing is checked first
    assert cause(seen, stop)["cause"] == "mechanical"
    assert cause(seen, reverse)["cause"] == "mechanical"
    assert cause(seen, cruise)["cause"] == "other"
    # slowing to 20 % of the top speed is neither a stop nor a reversal; a reversal needs a motion
    assert not ev.commanded_stop_or_reversal(np.tile([[0.24, 0.0]], (10, 1)), vel, 1.2)
    assert not ev.commanded_stop_or_reversal(np.tile([[-0.5, 0.0]], (10, 1)), np.zeros((10, 2)), 1.2)
    assert ev.classify_failure(False, False) == "sensing" and ev.classify_failure(True, False) == "other"


def test_hit_person_is_the_crowd_class_of_whoever_took_the_force():
    """A crowd of inattentive walkers only (the reset kernel draws the flags from the crowd config): the blind
    path follower drives at 0.8 m/s through it at 1.6 p/m^2, and every violation names that class; trials
    without one name none.
    Attentive walkers give way to it and standing people are rarely on its path, so those two classes are
    checked on the flags."""
    expected = "inattentive"
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=4, device="cpu")
    cfg.crowd.max_pedestrians, cfg.scene.num_layouts, cfg.scene.layout_seed = 8, 4, 1
    cfg.crowd.standing_fraction, cfg.crowd.inattentive_fraction = 0.0, 1.0
    cfg.task.episode_length_s = 4.0
    cfg.validate()
    env = WarpCrowdEnv(cfg)
    specs = [s for s in ev.trial_grid(36, 0, len(env.layouts), env.episodes.episodes_per_layout)
             if s.density_ppm2 == 1.6][:4]
    recs = ev.evaluate(env, make_baseline("follow", env), specs, progress=False)["trials"]
    hit = [r["hit_person"] for r in recs if r["violation"]]
    assert hit and set(hit) == {expected}, hit
    assert all(r["hit_person"] is None for r in recs if not r["violation"])
    assert ev.summarize(recs)["violation_hit_person"][expected] == len(hit)
    # every violation has a bearing, and its sector is the one the bearing names
    for r in (r for r in recs if r["violation"]):
        b = abs(r["violation_bearing_deg"])
        assert r["violation_sector"] == ("front" if b <= 45 else "side" if b <= 135 else "rear")
    assert sum(ev.summarize(recs)["violation_sector"].values()) == len(hit)
    assert [ev.person_class(f) for f in (0, 1, 2, 3)] == ["attentive", "standing", "inattentive", "standing"]
    # every walker of this crowd ignores the robot, so each trial's head count is its count of inattentive walkers
    assert all(r["num_inattentive"] == r["num_pedestrians"] > 0 and r["num_standing"] == 0 for r in recs)
    # the follower's command never exceeds its 0.8 m/s, so neither does its part toward anyone; a command after
    # the last sighting exists exactly when there was a sighting
    speed = make_baseline("follow", env).cruise
    for r in (r for r in recs if r["violation"]):
        assert abs(r["cmd_toward_at_violation_mps"]) <= speed + 1e-4
        assert (r["cmd_toward_after_seen_mps"] is None) == (r["hit_part_last_seen_s"] is None)
        if r["cmd_toward_after_seen_mps"] is not None:
            assert abs(r["cmd_toward_after_seen_mps"]) <= speed + 1e-4
    assert all(r["cmd_toward_at_violation_mps"] is None for r in recs if not r["violation"])


def test_each_trial_counts_its_crowd_classes_as_the_reset_drew_them():
    """num_standing / num_inattentive per trial, against crowds whose classes are known by construction: everyone
    standing (and inattentive too: standing is checked first, as person_class does), everyone an attentive
    walker, and everyone standing and nobody inattentive."""
    from warpcrowd.task import WarpCrowdEnv

    for standing, inattentive, expect in ((1.0, 1.0, "standing"), (0.0, 0.0, "attentive"), (1.0, 0.0, "standing")):
        cfg = WarpCrowdConfig(num_envs=2, device="cpu")
        cfg.crowd.max_pedestrians, cfg.scene.num_layouts, cfg.scene.layout_seed = 8, 4, 1
        cfg.crowd.standing_fraction, cfg.crowd.inattentive_fraction = standing, inattentive
        cfg.task.episode_length_s = 1.0
        cfg.validate()
        env = WarpCrowdEnv(cfg, render_depth=False)
        specs = [s for s in ev.trial_grid(18, 0, len(env.layouts), env.episodes.episodes_per_layout)
                 if s.density_ppm2 >= 1.0][:2]
        recs = ev.evaluate(env, make_baseline("freeze", env), specs, progress=False)["trials"]
        for r in recs:
            n = r["num_pedestrians"]
            assert n > 0
            assert (r["num_standing"], r["num_inattentive"]) == {"standing": (n, 0), "attentive": (0, 0)}[expect], r


def test_contact_approach_names_who_closed_the_gap():
    dt = 0.1
    # the robot drives at 0.6 m/s into a person standing 0.5 m ahead: 0.6 vs 0
    a = ev.contact_approach((0.0, 0.0), (0.6, 0.0), (0.5, 0.0), (0.5, 0.0), dt)
    assert a["initiator"] == "robot" and a["robot_approach_mps"] == pytest.approx(0.6)
    assert a["person_approach_mps"] == 0.0 and a["robot_speed_mps"] == pytest.approx(0.6)
    # a person walks at 1.3 m/s into a standing robot from behind-left (45 deg): only its speed along n counts
    c, s2 = math.cos(math.radians(135)), math.sin(math.radians(135))
    p1 = np.array([0.5 * c, 0.5 * s2])
    p0 = p1 - dt * 1.3 * np.array([0.0, -1.0])        # one step earlier: moving at 1.3 m/s in -y
    b = ev.contact_approach((0.0, 0.0), (0.0, 0.0), p0, p1, dt)
    assert b["initiator"] == "person" and b["robot_approach_mps"] == 0.0
    assert b["person_approach_mps"] == pytest.approx(1.3 * s2, rel=1e-9)       # -v_p . n = 1.3 sin(135 deg)
    # both: the robot backs away at 0.3 m/s while the person closes at 1.0 m/s
    c2 = ev.contact_approach((0.0, 0.0), (-0.3, 0.0), (0.6, 0.0), (0.5, 0.0), dt)
    assert c2["initiator"] == "person" and c2["robot_approach_mps"] == 0.0
    assert c2["person_approach_mps"] == pytest.approx(1.0)


def test_speed_toward_is_the_velocitys_part_along_the_line_to_the_person():
    # analytic: a person 0.5 m away at 60 deg; a 1 m/s command along +x has cos(60 deg) = 0.5 m/s toward them
    p = (2.0 + 0.5 * math.cos(math.radians(60)), -1.0 + 0.5 * math.sin(math.radians(60)))
    assert ev.speed_toward((2.0, -1.0), (1.0, 0.0), p) == pytest.approx(0.5)
    assert ev.speed_toward((2.0, -1.0), (-1.0, 0.0), p) == pytest.approx(-0.5)      # leading away: negative
    assert ev.speed_toward((0.0, 0.0), (0.0, 0.7), (0.0, 3.0)) == pytest.approx(0.7)
    assert ev.speed_toward((0.0, 0.0), (0.7, 0.0), (0.0, 3.0)) == pytest.approx(0.0, abs=1e-12)  # passing by


def test_contact_bearing_in_the_body_frame():
    # analytic: a robot at (1, 2) facing +y (yaw 90 deg); a person 0.5 m in the given world direction
    def at(world_deg, yaw_deg=90.0):
        a = math.radians(world_deg)
        return ev.contact_bearing((1.0, 2.0, math.radians(yaw_deg)), (1.0 + 0.5 * math.cos(a), 2.0 + 0.5 * math.sin(a)))
    assert at(90.0) == {"bearing_deg": pytest.approx(0.0, abs=1e-9), "sector": "front"}
    assert at(180.0)["bearing_deg"] == pytest.approx(90.0) and at(180.0)["sector"] == "side"      # on its left
    assert at(0.0)["bearing_deg"] == pytest.approx(-90.0) and at(0.0)["sector"] == "side"         # on its right
    assert at(-90.0) == {"bearing_deg": pytest.approx(180.0), "sector": "rear"}                 # behind: +180, not -180
    assert at(90.0 + 44.0)["sector"] == "front" and at(90.0 + 46.0)["sector"] == "side"
    assert at(90.0 - 136.0)["sector"] == "rear" and at(90.0 - 134.0)["sector"] == "side"
    assert at(90.0 + 30.0, yaw_deg=90.0 + 720.0)["bearing_deg"] == pytest.approx(30.0)           # yaw wraps


def test_summary_bins_and_std():
    def rec(d, ok, t):
        return {"density": d, "bin": ev.density_bin(d), "success": ok, "reached_goal": t is not None,
                "time_to_goal_s": t, "violation": not ok, "timeout": t is None and ok, "physics_blowup": False,
                "failure_cause": None if ok else "other", "contact": not ok, "contacts": 0 if ok else 1,
                "time_in_contact_s": 0.0, "peak_force_N": 10.0 if ok else 200.0, "p95_force_N": None if ok else 150.0,
                "impulse_Ns": 0.0, "max_simultaneous_contacts": 0, "freezing_rate": 0.0, "path_length_ratio": 1.0,
                "min_distance_m": 0.5, "intrusion_time_s": 0.0, "jerk_rms_mps3": 1.0, "num_pedestrians": 3,
                "density_effective_ppm2": d, "region_force_ratio": {n: 0.0 for n in ev.REGION_NAMES},
                "violation_initiator": None if ok else "person", "robot_speed_at_violation_mps": None if ok else 0.2}

    s = ev.summarize_all([rec(0.2, True, 10.0), rec(0.4, True, 12.0), rec(1.0, False, None), rec(1.6, True, None)])
    lo = s["bins"]["<1.0"]
    assert lo["n"] == 2 and lo["success"] == 1.0 and lo["time_mean_s"] == 11.0
    assert lo["time_std_s"] == pytest.approx(math.sqrt(2.0))              # sample std (ddof = 1)
    assert s["bins"]["=1.0"]["success"] == 0.0 and s["bins"]["=1.0"]["failure_causes"]["other"] == 1
    assert s["bins"]["=1.0"]["violation_initiator"] == {"robot": 0, "person": 1}
    assert s["bins"]["=1.0"]["robot_speed_at_violation_mean_mps"] == pytest.approx(0.2)
    assert s["bins"][">1.0"]["goal_rate"] == 0.0 and s["bins"][">1.0"]["time_mean_s"] is None
    assert set(s["levels"]) == {"0.2", "0.4", "1.0", "1.6"}
    assert "96 %" in ev.format_table(s)
