"""Depth camera against analytic geometry (CPU): walls, capsules, floor, range gates, blind zone, resets of
static boxes, parked bodies, world isolation, noise and the frame history.

The expected images come from a small numpy ray caster written here from the stated conventions (pinhole
with fx = W / (2 tan(hfov/2)), fy = H / (2 tan(vfov/2)), pixel centres, row 0 at the top; camera on a planar
robot; z-depth), independent of the library's kernels.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

wp.config.enable_backward = False
wp.config.log_level = wp.LOG_WARNING

import newton  # noqa: E402

from warpcrowd.config import CameraConfig  # noqa: E402
from warpcrowd.sensors import DepthSensor  # noqa: E402

DEV = "cpu"
TOL_M = 0.01


# ----------------------------------------------------------------------------------------------------
# Scene building (the world builder's conventions: robot cylinder r 0.3, half height 0.25, origin z 0.25)
# ----------------------------------------------------------------------------------------------------


def quat_z(yaw):
    return wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), float(yaw))


def build(worlds, floor=True):
    """worlds: list of dicts with 'robot' (x, y, yaw), 'boxes' [(cx, cy, cz, yaw, hx, hy, hz)],
    'capsules' [(x, y, z, radius, half_height)] (vertical, each on its own dynamic body)."""
    b = newton.ModelBuilder()
    robots, box_shapes, capsule_bodies = [], [], []
    for w in worlds:
        b.begin_world()
        x, y, yaw = w["robot"]
        rb = b.add_body(xform=wp.transform((x, y, 0.25), quat_z(yaw)), label="robot")
        b.add_shape_cylinder(rb, radius=0.3, half_height=0.25)
        robots.append(rb)
        shapes = []
        for cx, cy, cz, byaw, hx, hy, hz in w.get("boxes", []):
            shapes.append(b.add_shape_box(-1, xform=wp.transform((cx, cy, cz), quat_z(byaw)), hx=hx, hy=hy, hz=hz))
        box_shapes.append(shapes)
        bodies = []
        for px, py, pz, r, hh in w.get("capsules", []):
            body = b.add_body(xform=wp.transform((px, py, pz), wp.quat_identity()))
            b.add_shape_capsule(body, radius=r, half_height=hh)
            bodies.append(body)
        capsule_bodies.append(bodies)
        b.end_world()
    if floor:
        b.add_ground_plane()
    model = b.finalize(device=DEV)
    state = model.state()
    robot_body = wp.array(np.array(robots, dtype=np.int32), dtype=wp.int32, device=DEV)
    return model, state, robot_body, box_shapes, capsule_bodies


# ----------------------------------------------------------------------------------------------------
# Analytic ray caster (numpy)
# ----------------------------------------------------------------------------------------------------


def camera_world_rays(cfg: CameraConfig, robot, forward_m, height_m, yaw_offset, pitch_deg):
    """Camera origin and (H, W, 3) world rays scaled to unit forward component (so t == z-depth)."""
    x, y, yaw = robot
    psi = yaw + yaw_offset
    p = math.radians(pitch_deg)
    fwd = np.array([math.cos(p) * math.cos(psi), math.cos(p) * math.sin(psi), -math.sin(p)])
    right = np.array([math.sin(psi), -math.cos(psi), 0.0])
    up = np.cross(right, fwd)
    W, H = cfg.width_px, cfg.height_px
    fx = W / (2 * math.tan(math.radians(cfg.hfov_deg) / 2))
    fy = H / (2 * math.tan(math.radians(cfg.vfov_deg) / 2))
    u = (np.arange(W) + 0.5 - W / 2) / fx
    v = (H / 2 - (np.arange(H) + 0.5)) / fy
    uu, vv = np.meshgrid(u, v)
    d = fwd + uu[..., None] * right + vv[..., None] * up
    origin = np.array([x + forward_m * math.cos(yaw), y + forward_m * math.sin(yaw), height_m])
    return origin, d


def front_rays(cfg, robot):
    return camera_world_rays(cfg, robot, cfg.mount_forward_m, cfg.mount_height_m, 0.0, cfg.pitch_down_deg)


def hit_floor(o, d):
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[..., 2]
    return np.where((d[..., 2] < 0) & (t > 0), t, np.inf)


def hit_box(o, d, box):
    cx, cy, cz, yaw, hx, hy, hz = box
    c, s = math.cos(yaw), math.sin(yaw)
    r = o - np.array([cx, cy, cz])
    ol = np.array([c * r[0] + s * r[1], -s * r[0] + c * r[1], r[2]])
    dl = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1)
    half = np.array([hx, hy, hz])
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (-half - ol) / dl
        t1 = (half - ol) / dl
    tn = np.nanmax(np.minimum(t0, t1), axis=-1)
    tf = np.nanmin(np.maximum(t0, t1), axis=-1)
    return np.where((tf >= tn) & (tn > 0), tn, np.inf)


def hit_capsule(o, d, cap):
    px, py, pz, r, hh = cap
    best = np.full(d.shape[:-1], np.inf)
    # cylinder side
    ox, oy = o[0] - px, o[1] - py
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    bq = 2 * (ox * d[..., 0] + oy * d[..., 1])
    cq = ox * ox + oy * oy - r * r
    disc = bq * bq - 4 * a * cq
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-bq - np.sqrt(disc)) / (2 * a)
    z = o[2] + t * d[..., 2]
    ok = (disc >= 0) & (t > 0) & (np.abs(z - pz) <= hh)
    best = np.where(ok, t, best)
    for zc in (pz - hh, pz + hh):
        oc = o - np.array([px, py, zc])
        a = np.sum(d * d, -1)
        bq = 2 * np.sum(oc * d, -1)
        cq = oc @ oc - r * r
        disc = bq * bq - 4 * a * cq
        with np.errstate(invalid="ignore"):
            t = (-bq - np.sqrt(disc)) / (2 * a)
        best = np.where((disc >= 0) & (t > 0) & (t < best), t, best)
    return best


def analytic_depth(cfg, o, d, boxes=(), capsules=(), floor=True):
    t = hit_floor(o, d) if floor else np.full(d.shape[:-1], np.inf)
    for bx in boxes:
        t = np.minimum(t, hit_box(o, d, bx))
    for cp in capsules:
        t = np.minimum(t, hit_capsule(o, d, cp))
    return np.where((t >= cfg.min_range_m) & (t <= cfg.max_range_m), t, 0.0)


def assert_depth_close(got, want, tol=TOL_M, guard=0.02, cfg=None):
    """Pixel-wise check; pixels whose analytic depth lies within ``guard`` of a range gate are skipped."""
    mask = np.ones(want.shape, bool)
    if cfg is not None:
        for gate in (cfg.min_range_m, cfg.max_range_m):
            mask &= ~((np.abs(want - gate) < guard) | ((want == 0) & (got != 0) & (np.abs(got - gate) < guard)))
    err = np.abs(got - want)[mask]
    bad = int(np.sum(err > tol))
    assert bad == 0, f"{bad} of {mask.sum()} pixels off by > {tol} m (max {err.max():.4f} m)"


def quiet_cfg(**kw):
    kw.setdefault("noise_std_m_per_m2", 0.0)
    kw.setdefault("dropout_prob", 0.0)
    return CameraConfig(**kw)


WALL = (3.1, 0.0, 1.5, 0.0, 0.1, 20.0, 1.5)   # face at x = 3.0, z in [0, 3]


# ----------------------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------------------


def test_wall_frontal_and_at_an_angle():
    cfg = quiet_cfg()
    robots = [(0.0, 0.0, 0.0), (0.0, 0.0, math.radians(30.0))]
    model, state, rb, _, _ = build([{"robot": r, "boxes": [WALL]} for r in robots])
    sensor = DepthSensor(model, cfg, rb, seed=0)
    depth = sensor.render(state).numpy()
    assert depth.shape == (2, cfg.height_px, cfg.width_px)
    for w, robot in enumerate(robots):
        o, d = front_rays(cfg, robot)
        want = analytic_depth(cfg, o, d, boxes=[WALL])
        assert_depth_close(depth[w], want, cfg=cfg)
    # frontal wall: the middle row's wall pixels are all ~ (3.0 - 0.3) / cos(pitch) * cos(...) -> z-depth
    # of a vertical plane at distance 2.7 seen from a pitched camera, at the optical axis height.
    py = cfg.height_px // 2
    o, d = front_rays(cfg, robots[0])
    assert abs(depth[0, py, cfg.width_px // 2] - (2.7 / d[py, cfg.width_px // 2, 0])) < TOL_M


def test_capsule_centre_pixel():
    cfg = quiet_cfg()
    cap = (2.5, 0.0, 0.6, 0.2, 0.4)            # vertical, cylinder part z in [0.2, 1.0]
    model, state, rb, _, _ = build([{"robot": (0.0, 0.0, 0.0), "capsules": [cap]}])
    depth = DepthSensor(model, cfg, rb, seed=0).render(state).numpy()[0]
    o, d = front_rays(cfg, (0.0, 0.0, 0.0))
    want = analytic_depth(cfg, o, d, capsules=[cap])
    py, px = cfg.height_px // 2, cfg.width_px // 2
    assert want[py, px] < hit_floor(o, d)[py, px]          # the centre pixel does see the capsule
    assert abs(depth[py, px] - want[py, px]) < TOL_M
    assert 1.8 < depth[py, px] < 2.1
    assert_depth_close(depth, want, cfg=cfg)


def test_range_gates_invalid_pixels():
    cfg = quiet_cfg()
    far_wall = (10.4, 0.0, 0.0, 0.0, 0.1, 30.0, 5.0)      # face at x = 10.3, z in [-5, 5], no floor
    near_box = (0.3 + 0.15 + 0.5, 0.0, 0.8, 0.0, 0.5, 3.0, 3.0)   # face 0.15 m ahead of the camera
    model, state, rb, _, _ = build([{"robot": (0.0, 0.0, 0.0), "boxes": [far_wall]},
                                    {"robot": (0.0, 0.0, 0.0), "boxes": [near_box]}], floor=False)
    depth = DepthSensor(model, cfg, rb, seed=0).render(state).numpy()
    o, d = front_rays(cfg, (0.0, 0.0, 0.0))
    t_far = hit_box(o, d, far_wall)
    want = analytic_depth(cfg, o, d, boxes=[far_wall], floor=False)
    assert np.sum(t_far > cfg.max_range_m + 0.05) > 100 and np.sum(t_far < cfg.max_range_m - 0.05) > 100
    assert np.all(depth[0][t_far > cfg.max_range_m + 0.02] == 0.0)
    assert_depth_close(depth[0], want, cfg=cfg)
    assert np.all(depth[1] == 0.0)                         # everything nearer than min_range_m


def test_floor_matches_ground_intersection():
    cfg = quiet_cfg(pitch_down_deg=20.0)
    robot = (1.0, -2.0, math.radians(-60.0))
    model, state, rb, _, _ = build([{"robot": robot}])
    depth = DepthSensor(model, cfg, rb, seed=0).render(state).numpy()[0]
    o, d = front_rays(cfg, robot)
    want = analytic_depth(cfg, o, d)
    assert np.all(depth[0] == 0.0)                          # top row: above the horizon (9 deg up)
    assert np.all(depth[-1] > 0.0)
    assert_depth_close(depth, want, cfg=cfg)
    # lowest row meets the floor at height / tan(pitch + vfov/2 - half a pixel) ahead
    p = math.radians(cfg.pitch_down_deg)
    ang = math.atan((cfg.height_px / 2 - 0.5) / (cfg.height_px / (2 * math.tan(math.radians(cfg.vfov_deg) / 2))))
    horiz = cfg.mount_height_m / math.tan(p + ang)
    z = horiz * math.cos(p) + cfg.mount_height_m * math.sin(p)
    mid = cfg.width_px // 2
    assert abs(depth[-1, mid] - z) < 0.02


def test_blind_zone_lower_leg():
    """A lower leg (r 0.07, floor to 0.45 m) 0.2 m in front of the rim is invisible; at 1.5 m it is seen."""
    cfg = quiet_cfg()
    r, top = 0.07, 0.45
    hh = top / 2 - r
    near = (0.3 + 0.2 + r, 0.0, top / 2, r, hh)
    far = (0.3 + 1.5 + r, 0.0, top / 2, r, hh)
    model, state, rb, _, _ = build([{"robot": (0.0, 0.0, 0.0), "capsules": [near]},
                                    {"robot": (0.0, 0.0, 0.0), "capsules": [far]}])
    depth = DepthSensor(model, cfg, rb, seed=0).render(state).numpy()
    o, d = front_rays(cfg, (0.0, 0.0, 0.0))
    floor_only = analytic_depth(cfg, o, d)
    assert_depth_close(depth[0], floor_only, cfg=cfg)       # not seen
    seen = depth[1] < floor_only - 0.05
    assert seen.sum() >= 4
    assert_depth_close(depth[1], analytic_depth(cfg, o, d, capsules=[far]), cfg=cfg)


def test_extra_cameras_down_and_rear():
    cfg = quiet_cfg(extra_cameras=["down", "rear"])
    back_wall = (-2.6, 0.0, 1.5, 0.0, 0.1, 20.0, 1.5)      # face at x = -2.5
    robot = (0.5, 0.3, math.radians(15.0))
    model, state, rb, _, _ = build([{"robot": robot, "boxes": [WALL, back_wall]}])
    sensor = DepthSensor(model, cfg, rb, seed=0)
    assert sensor.rig.names == ("front", "down", "rear")
    depth = sensor.render(state).numpy()
    assert depth.shape == (3, cfg.height_px, cfg.width_px)
    boxes = [WALL, back_wall]
    mounts = [(cfg.mount_forward_m, 0.0, cfg.pitch_down_deg), (cfg.mount_forward_m, 0.0, cfg.pitch_down_deg + 45.0),
              (-cfg.mount_forward_m, math.pi, cfg.pitch_down_deg)]
    for c, (fwd, yaw_off, pitch) in enumerate(mounts):
        o, d = camera_world_rays(cfg, robot, fwd, cfg.mount_height_m, yaw_off, pitch)
        assert_depth_close(depth[c], analytic_depth(cfg, o, d, boxes=boxes), cfg=cfg)
    # the down camera sees the floor from < 0.1 m ahead of the rim
    o, d = camera_world_rays(cfg, robot, cfg.mount_forward_m, cfg.mount_height_m, 0.0, cfg.pitch_down_deg + 45)
    nearest = cfg.mount_height_m / math.tan(math.radians(cfg.pitch_down_deg + 45 + cfg.vfov_deg / 2))
    assert nearest < 0.1 and np.all(depth[1, -1] > 0)
    sensor.update(state)
    assert tuple(sensor.history.shape) == (1, cfg.history * 3, cfg.height_px, cfg.width_px)


def test_static_box_moved_by_shape_transform_is_seen_after_refit():
    cfg = quiet_cfg()
    model, state, rb, box_shapes, _ = build([{"robot": (0.0, 0.0, 0.0), "boxes": [WALL]}])
    sensor = DepthSensor(model, cfg, rb, seed=0)
    o, d = front_rays(cfg, (0.0, 0.0, 0.0))
    assert_depth_close(sensor.render(state).numpy()[0], analytic_depth(cfg, o, d, boxes=[WALL]), cfg=cfg)

    # what a reset does: rewrite the static shape's transform and half extents on the device
    moved = (4.6, 1.0, 1.0, math.radians(20.0), 0.4, 1.5, 1.0)
    s = box_shapes[0][0]
    tf = model.shape_transform.numpy()
    tf[s] = [moved[0], moved[1], moved[2], *quat_z(moved[3])]
    scale = model.shape_scale.numpy()
    scale[s] = moved[4:]
    wp.copy(model.shape_transform, wp.array(tf, dtype=wp.transform, device=DEV))
    wp.copy(model.shape_scale, wp.array(scale, dtype=wp.vec3, device=DEV))

    want = analytic_depth(cfg, o, d, boxes=[moved])
    stale = DepthSensor(model, cfg, rb, seed=0, bvh_update="none").render(state).numpy()[0]
    assert np.sum(np.abs(stale - want) > 0.1) > 100          # Newton needs the BVH refit to see the change
    assert_depth_close(sensor.render(state).numpy()[0], want, cfg=cfg)


def test_parked_bodies_and_world_isolation():
    cfg = quiet_cfg()
    parked = (1.0, 0.0, -50.0, 0.17, 0.28)                  # a parked pedestrian torso far below the floor
    box1 = (6.1, 0.0, 1.0, 0.0, 0.1, 20.0, 1.0)
    pillar = (2.5, -0.5, 1.0, math.radians(30.0), 0.3, 0.3, 1.0)
    model, state, rb, _, _ = build([{"robot": (0.0, 0.0, 0.0), "boxes": [WALL], "capsules": [parked]},
                                    {"robot": (0.0, 0.0, 0.0), "boxes": [box1, pillar]}])
    depth = DepthSensor(model, cfg, rb, seed=0).render(state).numpy()
    o, d = front_rays(cfg, (0.0, 0.0, 0.0))
    assert_depth_close(depth[0], analytic_depth(cfg, o, d, boxes=[WALL]), cfg=cfg)
    assert_depth_close(depth[1], analytic_depth(cfg, o, d, boxes=[box1, pillar]), cfg=cfg)

    # without a floor, a camera looking down (lowest ray 89 deg) at a parked body 50 m below sees nothing
    cfg2 = quiet_cfg(pitch_down_deg=60.0)
    big = (0.5, 0.0, -50.0, 3.0, 0.5)
    model2, state2, rb2, _, _ = build([{"robot": (0.0, 0.0, 0.0), "capsules": [big]}], floor=False)
    assert np.all(DepthSensor(model2, cfg2, rb2, seed=0).render(state2).numpy() == 0.0)


def test_bvh_rebuild_matches_refit_after_large_motion():
    """After bodies moved far from where finalize built the tree, rebuild and refit render the same images
    (the rebuilt tree keeps every world's shapes in its own group)."""
    cfg = quiet_cfg()
    caps = [(1.5 + 0.7 * i, -1.0 + 0.5 * (i % 5), 0.6, 0.2, 0.4) for i in range(8)]
    worlds = [{"robot": (0.0, 0.0, 0.0), "boxes": [WALL], "capsules": caps},
              {"robot": (0.0, 0.0, 0.4), "boxes": [(4.1, 0.0, 1.5, 0.3, 0.1, 20.0, 1.5)], "capsules": caps[:3]}]
    model, state, rb, _, bodies = build(worlds)
    q = state.body_q.numpy()
    rng = np.random.default_rng(3)
    moved = []
    for w, bw in enumerate(bodies):
        ps = []
        for body in bw:
            x, y = rng.uniform(0.8, 2.8), rng.uniform(-2.0, 2.0)
            q[body, :2] = (x, y)
            ps.append((x, y, 0.6, 0.2, 0.4))
        moved.append(ps)
    state.body_q.assign(q)
    a = DepthSensor(model, cfg, rb, seed=0, bvh_update="refit").render(state).numpy()
    b = DepthSensor(model, cfg, rb, seed=0, bvh_update="rebuild").render(state).numpy()
    np.testing.assert_array_equal(a, b)
    for w in range(2):
        o, d = front_rays(cfg, worlds[w]["robot"])
        assert_depth_close(b[w], analytic_depth(cfg, o, d, boxes=worlds[w]["boxes"], capsules=moved[w]), cfg=cfg)


def test_intersect_ray_backend_matches():
    cfg = quiet_cfg()
    cap = (2.5, 0.4, 0.6, 0.2, 0.4)
    model, state, rb, _, _ = build([{"robot": (0.0, 0.0, 0.3), "boxes": [WALL], "capsules": [cap]}])
    a = DepthSensor(model, cfg, rb, seed=0).render(state).numpy()
    b = DepthSensor(model, cfg, rb, seed=0, backend="intersect_ray").render(state).numpy()
    assert np.max(np.abs(a - b)) < 1e-3


# ----------------------------------------------------------------------------------------------------
# Noise and history
# ----------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def wall_scene():
    # two worlds facing a near wall: every pixel valid (wall + floor within range)
    return build([{"robot": (0.0, 0.0, 0.0), "boxes": [WALL]}, {"robot": (0.0, 0.0, 0.5), "boxes": [WALL]}])


def test_noise_is_seeded(wall_scene):
    model, state, rb, _, _ = wall_scene
    cfg = CameraConfig(noise_std_m_per_m2=0.01, dropout_prob=0.05)

    def frames(seed, n=3):
        s = DepthSensor(model, cfg, rb, seed=seed)
        out = []
        for _ in range(n):
            s.update(state)
            out.append(s.noisy_depth_m.numpy().copy())
        return out, s.depth_m.numpy()

    a, clean = frames(1)
    b, _ = frames(1)
    c, _ = frames(2)
    for fa, fb, fc in zip(a, b, c):
        np.testing.assert_array_equal(fa, fb)
        assert np.mean(fa != fc) > 0.5
    assert np.mean(a[0] != a[1]) > 0.5                      # frames differ from each other
    assert np.mean(a[0][0] != a[0][1]) > 0.5                # and worlds from each other
    # axial noise scale: (z' - z) / (c z^2) ~ N(0, 1) on valid, not dropped pixels
    valid = (clean > 0) & (a[0] > 0)
    zs = clean[valid]
    ratio = (a[0][valid] - zs) / (cfg.noise_std_m_per_m2 * zs ** 2)
    assert abs(np.std(ratio) - 1.0) < 0.05 and abs(np.mean(ratio)) < 0.05


def test_dropout_fraction(wall_scene):
    model, state, rb, _, _ = wall_scene
    p = 0.1
    cfg = CameraConfig(noise_std_m_per_m2=0.0, dropout_prob=p)
    s = DepthSensor(model, cfg, rb, seed=7)
    dropped, n = 0, 0
    for _ in range(5):
        s.update(state)
        clean, noisy = s.depth_m.numpy(), s.noisy_depth_m.numpy()
        valid = clean > 0
        n += int(valid.sum())
        dropped += int(np.sum(noisy[valid] == 0))
    assert n > 0.9 * 5 * clean.size
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(dropped / n - p) < 3 * sigma, (dropped / n, p, sigma)


def test_noise_scale_per_world(wall_scene):
    """World 0 at noise_scale 0 sees the clean frame; world 1 at 2 gets twice the axial noise std and twice the
    dropout (the randomization.depth_noise_scale draw)."""
    model, state, rb, _, _ = wall_scene
    p, c = 0.05, 0.01
    cfg = CameraConfig(noise_std_m_per_m2=c, dropout_prob=p)
    s = DepthSensor(model, cfg, rb, seed=3, noise_scale=wp.array([0.0, 2.0], dtype=float, device=DEV))
    ratios, dropped, n = [], 0, 0
    for _ in range(5):
        s.update(state)
        clean, noisy = s.depth_m.numpy(), s.noisy_depth_m.numpy()
        np.testing.assert_array_equal(noisy[0], clean[0])
        valid = clean[1] > 0
        n += int(valid.sum())
        dropped += int(np.sum(noisy[1][valid] == 0))
        kept = valid & (noisy[1] > 0)
        ratios.append((noisy[1][kept] - clean[1][kept]) / (c * clean[1][kept] ** 2))
    assert abs(np.std(np.concatenate(ratios)) - 2.0) < 0.1
    sigma = math.sqrt(2 * p * (1 - 2 * p) / n)
    assert abs(dropped / n - 2 * p) < 3 * sigma, (dropped / n, 2 * p, sigma)
    with pytest.raises(ValueError, match="noise_scale has 3 entries"):
        DepthSensor(model, cfg, rb, noise_scale=wp.ones(3, dtype=float, device=DEV))


def test_history_order_and_per_world_reset():
    cfg = quiet_cfg(history=3)
    model, state, rb, _, _ = build([{"robot": (0.0, 0.0, 0.0), "boxes": [WALL]},
                                    {"robot": (0.0, 0.0, 0.0), "boxes": [WALL]}])
    s = DepthSensor(model, cfg, rb, seed=0)
    K = cfg.history
    body_q = state.body_q.numpy()
    frames = []

    def step(x, reset=None):
        q = body_q.copy()
        q[rb.numpy(), 0] = x                               # move both robots: every frame differs
        state.body_q.assign(q)
        s.update(state, reset_mask=None if reset is None else wp.array(reset, dtype=wp.int32, device=DEV))
        frames.append(s.depth_m.numpy().reshape(2, 1, cfg.height_px, cfg.width_px) / cfg.max_range_m)

    step(0.0)
    h = s.history.numpy()
    for k in range(K):                                     # the first frame fills the whole history
        np.testing.assert_allclose(h[:, k], frames[0][:, 0], atol=1e-6)
    for i in range(1, 5):
        step(0.2 * i)
    h = s.history.numpy()
    for k in range(K):                                     # oldest -> newest
        np.testing.assert_allclose(h[:, k], frames[len(frames) - K + k][:, 0], atol=1e-6)

    step(1.2, reset=[0, 1])                                # world 1 reset: refilled; world 0 shifts on
    h = s.history.numpy()
    for k in range(K):
        np.testing.assert_allclose(h[1, k], frames[-1][1, 0], atol=1e-6)
        np.testing.assert_allclose(h[0, k], frames[len(frames) - K + k][0, 0], atol=1e-6)

    s.reset(wp.array([1, 0], dtype=wp.int32, device=DEV))  # reset() then update(): same, for world 0
    step(1.4)
    h = s.history.numpy()
    for k in range(K):
        np.testing.assert_allclose(h[0, k], frames[-1][0, 0], atol=1e-6)
    np.testing.assert_allclose(h[1, K - 1], frames[-1][1, 0], atol=1e-6)
    np.testing.assert_allclose(h[1, K - 2], frames[-2][1, 0], atol=1e-6)
    # the torch view is the same memory, normalised to [0, 1]
    t = s.history
    assert t.data_ptr() == s.history.data_ptr() and float(t.max()) <= 1.0 and float(t.min()) >= 0.0
