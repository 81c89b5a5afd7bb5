"""Tests of warpcrowd.recording on CPU: two worlds (world 1 recorded), 6 pedestrian slots (3 active, 3 parked),
a 1 s episode.

What is checked (one recorded episode shared by the tests, < 60 s warm):
1. The USD stage opens with pxr, passes OpenUSD's compliance checks (``check_stage``: ComplianceChecker where
   the USD build has it, else every UsdValidation validator), has upAxis Z, metersPerUnit 1,
   timeCodesPerSecond = framesPerSecond = 10 and start/end time codes of the recorded steps.
2. The prim layout: /World/Hallway cubes (floor + one per used box slot, placed like the sim's box slots),
   /World/Robot (Xform + Cylinder), /World/Pedestrians/pedPP (Xform + torso/legR/legL Capsules),
   /World/Goal at the end of the A* path, /World/Path (BasisCurves through the path points).
3. At every time code, the translate/orient of each /World/Pedestrians/pedPP equal the torso body pose the
   test itself read from the simulation after that step (1e-5; in fact exact), the capsules' composed world
   poses equal the sim's body * shape poses, the robot's pose equals the robot body's, and parked
   pedestrians are invisible (active ones visible).
4. The episode's end: the env resets a finished world inside ``step``; the stage's last frame is the
   terminal state (captured by the test's own wrapper of ``world.reset``), not the next episode's start,
   and nothing is recorded after it. ``close`` removes the recorder's wrapper.
5. The depth ``.npz`` frames equal the sensor's ``noisy_depth_m`` frames read by the test at each step
   (exact), ``history_newest`` is their normalised copy, the camera model is stored, the PNG strip is a PNG,
   and no temporary files are left behind.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from warpcrowd.config import WarpCrowdConfig
from warpcrowd.recording import (DepthRecorder, RecordingError, UsdRolloutRecorder, _relative, check_stage, ped_name,
                                 strip_indices)

P = 6                 # pedestrian slots
ACTIVE = 3            # people spawned (the other slots stay parked)
MAX_STEPS = 14        # more than the 10-step episode: the recording must stop at the episode's end
TOL = 1e-5
W = 1                 # the recorded world (not 0: body, shape and camera offsets must be right)


def _small_cfg() -> WarpCrowdConfig:
    cfg = WarpCrowdConfig(num_envs=2, device="cpu", seed=0)
    cfg.crowd.max_pedestrians = P
    cfg.scene.num_layouts = 2
    cfg.task.episodes_per_layout = 4
    cfg.task.episode_length_s = 1.0   # 10 control steps: the time-out ends the episode inside the run
    return cfg


def _quat_to_matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _pose_matrix(q7) -> np.ndarray:
    """4x4 column-vector matrix of a (x, y, z, qx, qy, qz, qw) pose."""
    q = np.asarray(q7, np.float64)
    m = np.eye(4)
    m[:3, :3] = _quat_to_matrix(q[3:] / np.linalg.norm(q[3:]))
    m[:3, 3] = q[:3]
    return m


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from warpcrowd.task import WarpCrowdEnv

    out = tmp_path_factory.mktemp("recording")
    env = WarpCrowdEnv(_small_cfg())
    world = env.world
    lay = 0
    density = ACTIVE / float(world.layout_free_area_host[lay])     # round(density * area) = ACTIVE people
    env.reset_trials([1, lay], [0, 1], [5, 7], [0.5, density])
    b0 = int(world.model.body_world_start.numpy()[W])
    nb = world.bodies_per_world

    # the test's own view of the terminal state: wrap world.reset before the recorder does
    pre_reset = {}
    original_reset = world.reset

    def test_reset(mask):
        if mask.numpy()[W]:
            pre_reset.setdefault("body_q", world.state_0.body_q.numpy()[b0:b0 + nb].copy())
        return original_reset(mask)

    world.reset = test_reset
    usd_path, npz_path = out / "episode.usda", out / "depth.npz"
    rec = UsdRolloutRecorder(env, W, path=usd_path)
    dep = DepthRecorder(env, W, path=npz_path, max_panels=4)
    view = W * env.depth.num_cams
    sim_body_q, sim_active, sim_depth = [], [], []

    def read_sim():
        sim_body_q.append(world.state_0.body_q.numpy()[b0:b0 + nb].copy())
        sim_active.append(world.ped_active.numpy()[W].copy())

    assert rec.record(0) and dep.record(0)
    read_sim()
    sim_depth.append(env.depth.noisy_depth_m.numpy()[view].copy())
    done_step = None
    action = torch.tensor([[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]])
    for t in range(MAX_STEPS):
        _, _, dones, _ = env.step(action)
        recorded = rec.record(t + 1)
        depth_recorded = dep.record(t + 1)
        if done_step is None and bool(dones[W]):
            done_step = t + 1
            assert recorded and rec.ended and not depth_recorded
            sim_body_q.append(pre_reset["body_q"])
            sim_active.append(sim_active[-1])
            post_reset = world.state_0.body_q.numpy()[b0:b0 + nb].copy()
        elif done_step is None:
            assert recorded and depth_recorded
            read_sim()
            sim_depth.append(env.depth.noisy_depth_m.numpy()[view].copy())
        else:
            assert not recorded and not depth_recorded
    assert rec.close() == usd_path and dep.close() == npz_path
    yield dict(env=env, usd=usd_path, npz=npz_path, out=out, body_q=sim_body_q, active=sim_active,
               depth=sim_depth, done_step=done_step, post_reset=post_reset, test_reset=test_reset, b0=b0)
    world.reset = original_reset


def _stage(path):
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    assert stage is not None
    return stage


def test_stage_metadata_and_compliance(run):
    from pxr import UsdGeom

    stage = _stage(run["usd"])
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 10.0 and stage.GetFramesPerSecond() == 10.0
    assert stage.GetStartTimeCode() == 0.0 and stage.GetEndTimeCode() == float(run["done_step"])
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert check_stage(run["usd"]) == []


def test_compliance_check_catches_a_bad_stage(tmp_path):
    """Negative control: check_stage reports missing metadata and nested gprims."""
    from pxr import Usd, UsdGeom

    bad = tmp_path / "bad.usda"
    stage = Usd.Stage.CreateNew(str(bad))
    UsdGeom.Cube.Define(stage, "/A")
    UsdGeom.Sphere.Define(stage, "/A/B")
    stage.GetRootLayer().Save()
    problems = " ".join(check_stage(bad))
    assert "upAxis" in problems and "metersPerUnit" in problems and "Gprim" in problems


def test_prim_layout(run):
    from pxr import UsdGeom

    env, stage = run["env"], _stage(run["usd"])
    world = env.world
    assert stage.GetPrimAtPath("/World/Hallway").IsA(UsdGeom.Xform)
    cubes = {p.GetName(): p for p in stage.GetPrimAtPath("/World/Hallway").GetChildren() if p.IsA(UsdGeom.Cube)}
    assert "floor" in cubes
    box_pose, box_half = world.box_pose.numpy()[W], world.box_half.numpy()[W]
    used = np.nonzero(box_half[:, 0] > 0)[0]
    assert len(cubes) == 1 + len(used)
    for b in used:                                    # each box slot's cube sits where the sim's box is
        name = [n for n in cubes if n.endswith(f"_{b:02d}")]
        assert len(name) == 1
        m = np.array(UsdGeom.Xformable(cubes[name[0]]).ComputeLocalToWorldTransform(0)).T  # column-vector form
        np.testing.assert_allclose(m[:3, 3], [box_pose[b, 0], box_pose[b, 1], box_half[b, 2]], atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(m[:3, :3], axis=0), 2 * box_half[b], atol=1e-6)
        assert math.isclose(math.atan2(m[1, 0], m[0, 0]), box_pose[b, 2], abs_tol=1e-6)
    robot = stage.GetPrimAtPath("/World/Robot")
    assert robot.IsA(UsdGeom.Xform) and stage.GetPrimAtPath("/World/Robot/base").IsA(UsdGeom.Cylinder)
    base = UsdGeom.Cylinder(stage.GetPrimAtPath("/World/Robot/base"))
    assert math.isclose(base.GetRadiusAttr().Get(), env.cfg.robot.radius_m, rel_tol=1e-6)
    assert math.isclose(base.GetHeightAttr().Get(), env.cfg.robot.height_m, rel_tol=1e-6)
    for p in range(P):
        root = stage.GetPrimAtPath(f"/World/Pedestrians/{ped_name(p)}")
        assert root.IsA(UsdGeom.Xform)
        for part in ("torso", "legR", "legL"):
            assert stage.GetPrimAtPath(f"{root.GetPath()}/{part}").IsA(UsdGeom.Capsule)
    torso = UsdGeom.Capsule(stage.GetPrimAtPath(f"/World/Pedestrians/{ped_name(0)}/torso"))
    assert math.isclose(torso.GetRadiusAttr().Get(), env.cfg.pedestrian.torso_radius_m, rel_tol=1e-6)
    assert math.isclose(torso.GetHeightAttr().Get(), 2 * env.cfg.pedestrian.torso_half_height_m, rel_tol=1e-6)
    # goal and path: the trial's A* path (layout 0, episode 1)
    row = 0 * world.num_episodes + 1
    n = int(env.episodes.path_len.reshape(-1)[row])
    path = env.episodes.path_xy.reshape(-1, *env.episodes.path_xy.shape[2:])[row, :n]
    curve = UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/Path"))
    assert curve and list(curve.GetCurveVertexCountsAttr().Get()) == [n]
    np.testing.assert_allclose(np.array(curve.GetPointsAttr().Get())[:, :2], path, atol=1e-6)
    goal = stage.GetPrimAtPath("/World/Goal")
    assert goal.IsA(UsdGeom.Cylinder)
    g = np.array(UsdGeom.Xformable(goal).ComputeLocalToWorldTransform(0)).T[:3, 3]
    np.testing.assert_allclose(g[:2], path[-1], atol=1e-6)


def test_pedestrian_transforms_match_the_simulation(run):
    from pxr import Usd, UsdGeom

    env, stage = run["env"], _stage(run["usd"])
    model = env.world.model
    b0 = run["b0"]
    shape_body, shape_xf = model.shape_body.numpy(), model.shape_transform.numpy()
    frames = run["body_q"]
    assert len(frames) == run["done_step"] + 1
    n_invisible = n_visible = 0
    cache = UsdGeom.XformCache()
    for t, bq in enumerate(frames):
        tc = Usd.TimeCode(t)
        cache.SetTime(tc)
        rob = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Robot"))
        ops = {op.GetOpName(): op for op in rob.GetOrderedXformOps()}
        np.testing.assert_allclose(np.array(ops["xformOp:translate"].Get(tc)), bq[0, :3], atol=TOL)
        for p in range(P):
            prim = stage.GetPrimAtPath(f"/World/Pedestrians/{ped_name(p)}")
            ops = {op.GetOpName(): op for op in UsdGeom.Xformable(prim).GetOrderedXformOps()}
            torso = bq[1 + 3 * p]
            np.testing.assert_allclose(np.array(ops["xformOp:translate"].Get(tc)), torso[:3], atol=TOL)
            q = ops["xformOp:orient"].Get(tc)
            np.testing.assert_allclose([*q.GetImaginary(), q.GetReal()], torso[3:], atol=TOL)
            vis = UsdGeom.Imageable(prim).ComputeVisibility(tc)
            active = bool(run["active"][t][p])
            assert vis == (UsdGeom.Tokens.inherited if active else UsdGeom.Tokens.invisible), (t, p)
            n_visible += active
            n_invisible += not active
            # every capsule's composed world pose = the sim's body pose * shape pose
            for k, part in enumerate(("torso", "legR", "legL")):
                body = b0 + 1 + 3 * p + k
                s = int(np.nonzero(shape_body == body)[0][0])
                want = _pose_matrix(bq[1 + 3 * p + k]) @ _pose_matrix(shape_xf[s])
                cap = stage.GetPrimAtPath(f"{prim.GetPath()}/{part}")
                got = np.array(cache.GetLocalToWorldTransform(cap)).T
                np.testing.assert_allclose(got, want, atol=TOL)
    assert n_invisible == (P - ACTIVE) * len(frames) and n_visible == ACTIVE * len(frames)


def test_episode_end_is_the_terminal_state(run):
    from pxr import Usd, UsdGeom

    stage = _stage(run["usd"])
    t_end = run["done_step"]
    assert t_end is not None and t_end <= 10
    robot = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Robot"))
    translate = [op for op in robot.GetOrderedXformOps() if op.GetOpName() == "xformOp:translate"][0]
    assert translate.GetTimeSamples() == list(range(t_end + 1))
    last = np.array(translate.Get(Usd.TimeCode(t_end)))
    np.testing.assert_allclose(last, run["body_q"][-1][0, :3], atol=TOL)       # pre-reset state ...
    assert np.linalg.norm(last[:2] - run["post_reset"][0, :2]) > 1e-3           # ... not the next start
    prev = np.array(translate.Get(Usd.TimeCode(t_end - 1)))
    assert np.linalg.norm(last[:2] - prev[:2]) < 0.2                            # continuous (1.2 m/s * 0.1 s)
    assert run["env"].world.reset is run["test_reset"]                          # recorder's wrapper removed


def test_depth_npz_and_png(run):
    env = run["env"]
    data = np.load(run["npz"])
    frames = data["frames"]
    want = np.stack(run["depth"])
    assert frames.dtype == np.float32 and frames.shape == (run["done_step"], 48, 64) == want.shape
    np.testing.assert_array_equal(frames, want)
    assert (frames == 0).any() and frames.max() <= env.cfg.camera.max_range_m
    np.testing.assert_allclose(data["history_newest"] * env.cfg.camera.max_range_m, frames, atol=1e-5)
    assert np.all((data["frames_clean"] == 0) | (frames == 0) | (np.abs(data["frames_clean"] - frames) < 0.5))
    np.testing.assert_allclose(data["intrinsics"], env.depth.rig.intrinsics)
    assert int(data["width"]) == 64 and int(data["height"]) == 48 and str(data["camera"]) == "front"
    np.testing.assert_array_equal(data["steps"], np.arange(run["done_step"]))
    png = run["npz"].with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    leftovers = [p.name for p in run["out"].iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_bad_requests(run):
    env = run["env"]
    with pytest.raises(RecordingError, match="world_index"):
        UsdRolloutRecorder(env, 2, path=run["out"] / "x.usda")
    with pytest.raises(RecordingError, match=r"\.usda"):
        UsdRolloutRecorder(env, 0, path=run["out"] / "x.txt")
    with pytest.raises(RecordingError, match="camera"):
        DepthRecorder(env, 0, path=run["out"] / "x.npz", camera="rear")
    with pytest.raises(RecordingError, match=r"\.npz"):
        DepthRecorder(env, 0, path=run["out"] / "x.png")
    assert env.world.reset is run["test_reset"]   # constructors that fail leave no wrapper behind


def test_relative_pose_and_strip_indices():
    rng = np.random.default_rng(0)
    for _ in range(20):
        root, body, shape = (np.concatenate([rng.normal(size=3), (q := rng.normal(size=4)) / np.linalg.norm(q)])
                             for _ in range(3))
        rel = _relative(root, body, shape)
        np.testing.assert_allclose(_pose_matrix(root) @ _pose_matrix(rel), _pose_matrix(body) @ _pose_matrix(shape),
                                   atol=1e-12)
    assert list(strip_indices(10, 4)) == [0, 3, 6, 9]
    assert list(strip_indices(3, 10)) == [0, 1, 2]
