"""Recording one world's episode for a person to look at: a time-sampled USD stage and the robot's depth frames.

This is an inspection tool, not part of the training loop: ``record()`` copies one world's state to the host
(a device sync) once per control step.

``UsdRolloutRecorder`` writes a stage that usdview opens and plays in real time (upAxis Z,
metersPerUnit 1, ``timeCodesPerSecond`` = the control rate, one time code per control step, time code
``t`` = the state after ``t`` control steps)::

    /World                          Xform (defaultPrim); customLayerData: world, layout, episode, density, ...
    /World/Hallway                  Xform, static
    /World/Hallway/floor            Cube: thin slab below z = 0 over the layout's occupancy grid
    /World/Hallway/<kind>_<bb>      Cube per used box slot of the world (kind from the layout: wall, ...)
    /World/Robot                    Xform, time-sampled translate (double3) + orient (quatd) = robot body pose
    /World/Robot/base               Cylinder (the robot's collision cylinder)
    /World/Robot/front              Cube marker on the front rim (shows the heading)
    /World/Pedestrians              Xform
    /World/Pedestrians/pedPP        Xform, time-sampled translate + orient = torso (root) body pose, exactly as
                                    simulated (float32 -> double); visibility "invisible" while parked
    /World/Pedestrians/pedPP/torso  Capsule, time-sampled local translate + orient (shape pose relative to the root)
    /World/Pedestrians/pedPP/legR   Capsule  (body 2 + 3p)
    /World/Pedestrians/pedPP/legL   Capsule  (body 3 + 3p)
    /World/Goal                     Cylinder disc of the goal radius at the goal (end of the A* path)
    /World/Path                     BasisCurves (linear) along the A* path, 2 cm above the floor

Per time code, ``warpcrowd:peakForceN`` on each pedestrian root (its peak contact force in that control step)
and on ``/World/Robot`` (the world's peak), and ``warpcrowd:action`` on the robot. Pedestrian capsules turn
red in proportion to ``peakForceN / pain_threshold``.

The last frame of an episode: ``WarpCrowdEnv.step`` resets a finished world before it returns, so the state
visible after that step is the *next* episode's start. While open, the recorder wraps ``env.world.reset``
(an instance attribute, removed by ``close``) and snapshots the world just before it is reset; the next
``record()`` writes that terminal state and ends the recording (``ended`` is True; later calls are ignored).

``DepthRecorder`` keeps the frames the policy sees for one world and camera: noisy z-depth in metres
(``DepthSensor.noisy_depth_m``, 0 = invalid), the noise-free gated depth and the newest normalised history
frame, and writes them to an ``.npz`` with the camera model, plus a PNG strip of every k-th frame.

``check_stage(path)`` runs OpenUSD's compliance checks on a written stage.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
import warp as wp

_USD_EXTS = (".usda", ".usd", ".usdc")
_PED_COLOR = (0.20, 0.45, 0.85)
_PED_STANDING_COLOR = (0.45, 0.45, 0.55)
_PED_INATTENTIVE_COLOR = (0.85, 0.55, 0.15)
_ROBOT_COLOR = (0.15, 0.75, 0.35)
_GOAL_COLOR = (1.0, 0.85, 0.1)
_PATH_COLOR = (0.9, 0.2, 0.9)
_FORCE_COLOR = (1.0, 0.0, 0.0)
_FLOOR_THICKNESS_M = 0.1


class RecordingError(ValueError):
    """A recording that cannot be made as asked (bad path, bad world index, ...)."""


# ------------------------------------------------------------------------------------------------ helpers


def _atomic_target(path: Path, suffix: str) -> str:
    """A temp file next to ``path`` (same directory, so ``os.replace`` is atomic) with ``suffix``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=str(path.parent))
    os.close(fd)
    return tmp


def _replace(tmp: str, final: Path) -> None:
    os.replace(tmp, final)


def _host(arr) -> np.ndarray:
    """Host copy of a Warp array or torch tensor (a sync; fine for an inspection tool)."""
    if isinstance(arr, wp.array):
        return arr.numpy()
    return arr.detach().cpu().numpy()


def _world_index(env, world_index: int) -> int:
    n = int(env.num_envs)
    if isinstance(world_index, bool) or not isinstance(world_index, (int, np.integer)) or not 0 <= world_index < n:
        raise RecordingError(f"world_index={world_index!r} is out of range; allowed [0, {n - 1}]")
    return int(world_index)


class PreResetTap:
    """Calls ``capture()`` just before ``world.reset`` resets ``world_index`` (wraps the instance's method)."""

    def __init__(self, world, world_index: int, capture):
        self.world = world
        self._had_instance_attr = "reset" in world.__dict__
        self._previous = world.__dict__.get("reset")
        original = world.reset

        def reset(mask, *a, **k):
            m = _host(mask).reshape(-1)
            if world_index < m.shape[0] and m[world_index] != 0:
                capture()
            return original(mask, *a, **k)

        self._wrapper = reset
        world.reset = reset

    def remove(self):
        if self.world.__dict__.get("reset") is not self._wrapper:
            return                                    # someone wrapped on top of us: leave their chain alone
        if self._had_instance_attr:
            self.world.reset = self._previous
        else:
            del self.world.reset


def check_stage(path) -> list[str]:
    """OpenUSD compliance problems of the stage at ``path`` (empty list: compliant).

    Uses ``UsdUtils.ComplianceChecker`` where this USD build has it (errors and failed checks). usd-core 26.8
    no longer ships it; there every validator of the UsdValidation framework that replaced it (what
    ``usdchecker`` runs: stage metadata, gprim encapsulation, composition, schema types, physics, shading,
    packaging) runs over all time samples, and its Error-type findings are returned.
    """
    from pxr import Usd, UsdUtils

    path = str(path)
    if hasattr(UsdUtils, "ComplianceChecker"):
        checker = UsdUtils.ComplianceChecker()
        checker.CheckCompliance(path)
        return list(checker.GetErrors()) + list(checker.GetFailedChecks())
    from pxr import UsdValidation

    stage = Usd.Stage.Open(path)
    if stage is None:
        return [f"{path}: Usd.Stage.Open failed"]
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    ctx = UsdValidation.ValidationContext(validators)
    try:
        errors = ctx.Validate(stage, UsdValidation.ValidationTimeRange())
    except TypeError:
        errors = ctx.Validate(stage)
    return [f"{e.GetIdentifier()}: {e.GetMessage()}" for e in errors
            if not e.HasNoError() and e.GetType() == UsdValidation.ValidationErrorType.Error]


# ------------------------------------------------------------------------------------------------ USD


class UsdRolloutRecorder:
    """Record world ``world_index`` of a ``WarpCrowdEnv`` as a time-sampled USD stage at ``path``.

    Args:
        env: the environment (``WarpCrowdEnv``).
        world_index: which world to record.
        path: output stage (``.usda`` text, ``.usd`` / ``.usdc`` binary); written by ``close()`` atomically
            (temp file in the same folder, then ``os.replace``).
        fps: ``timeCodesPerSecond`` of the stage; default the control rate, so it plays in real time.
        max_frames: stop recording after this many frames (None: no bound).

    Call ``record(step)`` once per control step (first right after the reset, with step 0), then ``close()``.
    Usable as a context manager.
    """

    def __init__(self, env, world_index: int = 0, *, path, fps: float | None = None, max_frames: int | None = None):
        self.env = env
        self.world_index = _world_index(env, world_index)
        self.path = Path(path)
        if self.path.suffix.lower() not in _USD_EXTS:
            raise RecordingError(f"USD output {str(path)!r} must end with one of {_USD_EXTS}")
        self.fps = float(fps if fps is not None else env.cfg.physics.control_hz)
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise RecordingError(f"fps={fps!r} must be > 0")
        self.max_frames = max_frames
        self.frames: list[dict] = []          # host copies, one per recorded control step
        self.ended = False                    # the episode finished (terminal frame written); later calls ignored
        self.closed = False
        self._header: dict | None = None
        self._terminal: dict | None = None
        self._tap = PreResetTap(env.world, self.world_index, self._capture_terminal)

    # -- reading the simulation -------------------------------------------------------------------------

    def _read_header(self) -> dict:
        """Static description of the world (once, at the first frame): shapes, boxes, layout, path, goal."""
        env, w = self.env, self.world_index
        world, model = env.world, env.world.model
        b0 = int(model.body_world_start.numpy()[w])
        nb = world.bodies_per_world
        shape_body = model.shape_body.numpy()
        stype, sxf, sscale = model.shape_type.numpy(), model.shape_transform.numpy(), model.shape_scale.numpy()
        shapes_of = {b: [int(s) for s in np.nonzero(shape_body == b)[0]] for b in range(b0, b0 + nb)}
        lay = int(_host(world.world_layout)[w])
        epi = int(_host(world.world_episode)[w])
        n_path = int(env.episodes.path_len[lay, epi])           # the task's path: cached A* of (layout, episode)
        path_xy = np.asarray(env.episodes.path_xy[lay, epi, :n_path], np.float64)
        layout = env.layouts[lay]
        return dict(
            body_start=b0, num_bodies=nb, shapes_of=shapes_of, shape_type=stype, shape_xform=sxf, shape_scale=sscale,
            box_pose=_host(world.box_pose)[w].astype(np.float64), box_half=_host(world.box_half)[w].astype(np.float64),
            layout_index=lay, episode_index=epi, layout=layout, path_xy=path_xy, goal_xy=path_xy[-1],
            ped_flags=_host(world.ped_flags)[w], density=float(_host(world.world_density)[w]),
            reset_count=int(_host(world.reset_count)[w]),
        )

    def _read_frame(self) -> dict:
        env, w, h = self.env, self.world_index, self._header
        world = env.world
        b0, nb = h["body_start"], h["num_bodies"]
        return dict(
            body_q=world.state_0.body_q[b0: b0 + nb].numpy().copy(),
            ped_active=_host(world.ped_active)[w].copy(),
            ped_peak_N=_host(world.ped_peak_N)[w].copy(),
            peak_N=float(_host(world.peak_force_N)[w]),
            action=_host(env.actions)[w].astype(np.float64).copy(),
            reset_count=int(_host(world.reset_count)[w]),
        )

    def _capture_terminal(self):
        if self.frames and not self.ended and self._terminal is None:
            self._terminal = self._read_frame()

    def record(self, step: int | None = None) -> bool:
        """Read the world's state now and store it as time code ``step`` (default: the next frame index).

        Returns False (and stores nothing) once the recording has ended: the episode finished, or
        ``max_frames`` frames are stored.
        """
        if self.closed:
            raise RecordingError("record() after close()")
        if self.ended or (self.max_frames is not None and len(self.frames) >= self.max_frames):
            return False
        if self._header is None:
            self._header = self._read_header()
        if self._terminal is not None:         # the world was reset inside the last env.step: keep its end state
            frame, self.ended = self._terminal, True
            self._terminal = None
        else:
            frame = self._read_frame()
            if frame["reset_count"] != self._header["reset_count"]:
                self.ended = True              # reset outside env.step (no snapshot): a new episode, not ours
                return False
        t = len(self.frames) if step is None else int(step)
        if self.frames and t <= self.frames[-1]["time"]:
            raise RecordingError(f"record(step={t}): time codes must increase (last {self.frames[-1]['time']})")
        frame["time"] = t
        self.frames.append(frame)
        return True

    # -- writing the stage ------------------------------------------------------------------------------

    def close(self) -> Path | None:
        """Write the stage (atomically) and stop watching resets. Returns the path (None if nothing recorded)."""
        if self.closed:
            return self.path if self.frames else None
        self.closed = True
        self._tap.remove()
        if not self.frames:
            return None
        stage = self._build_stage()
        tmp = _atomic_target(self.path, self.path.suffix)
        try:
            if not stage.GetRootLayer().Export(tmp):
                raise OSError(f"could not write USD stage {self.path}")
            _replace(tmp, self.path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _build_stage(self):
        from pxr import Gf, Usd, UsdGeom, Vt

        env, h, frames = self.env, self._header, self.frames
        cfg = env.cfg
        stage = Usd.Stage.CreateInMemory()
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(self.fps)
        stage.SetFramesPerSecond(self.fps)
        stage.SetStartTimeCode(frames[0]["time"])
        stage.SetEndTimeCode(frames[-1]["time"])
        world_prim = UsdGeom.Xform.Define(stage, "/World")
        stage.SetDefaultPrim(world_prim.GetPrim())
        lay = h["layout"]
        stage.GetRootLayer().customLayerData = {
            "warpcrowd:world": self.world_index, "warpcrowd:layout": str(lay.name),
            "warpcrowd:layoutIndex": h["layout_index"], "warpcrowd:episode": h["episode_index"],
            "warpcrowd:densityPpm2": h["density"], "warpcrowd:seed": int(cfg.seed),
            "warpcrowd:controlHz": float(cfg.physics.control_hz), "warpcrowd:frames": len(frames),
            "warpcrowd:episodeEnded": bool(self.ended),
        }
        d = Usd.TimeCode.Default()

        def color(prim, rgb, time=d):
            UsdGeom.Gprim(prim).GetDisplayColorAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, rgb))]), time)

        def pose_ops(xf):
            return (xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble),
                    xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble))

        set_pose = _set_pose

        self._author_hallway(stage, h)
        robot_ops, peak_attr, action_attr = self._author_robot(stage, h, pose_ops, color)
        peds = self._author_pedestrians(stage, h, pose_ops, color)
        self._author_goal_and_path(stage, h, color)
        thr = float(cfg.contact.pain_threshold_N)
        # every part of every pedestrian: (body index in the world, shape pose, ops, prim, base colour, ped)
        flat = [(body, sxf, ops, prim, base, p) for p, (_, _, _, parts) in enumerate(peds)
                for body, sxf, ops, prim, base in parts]
        part_body = np.array([f[0] for f in flat], np.int64)
        part_ped = np.array([f[5] for f in flat], np.int64)
        part_shape = np.array([f[1] for f in flat], np.float64).reshape(-1, 7)
        touched = np.zeros(len(peds), bool)           # pedestrians ever in contact get time-sampled colours
        for fr in frames:
            touched |= fr["ped_peak_N"] > 0.0
        for _body, _sxf, _ops, prim, base, p in flat:
            if not touched[p]:
                color(prim, base)
        for fr in frames:
            t = Usd.TimeCode(fr["time"])
            bq = fr["body_q"].astype(np.float64)
            set_pose(robot_ops, bq[0], t)
            peak_attr.Set(float(fr["peak_N"]), t)
            action_attr.Set(Gf.Vec3f(*map(float, fr["action"])), t)
            torso = bq[1 + 3 * np.arange(len(peds))]
            rel = _relative(torso[part_ped], bq[part_body], part_shape) if len(flat) else np.zeros((0, 7))
            for p, (root_ops, vis, force_attr, _) in enumerate(peds):
                set_pose(root_ops, torso[p], t)
                vis.Set(UsdGeom.Tokens.inherited if fr["ped_active"][p] else UsdGeom.Tokens.invisible, t)
                force_attr.Set(float(fr["ped_peak_N"][p]), t)
            a = np.clip(fr["ped_peak_N"] / thr, 0.0, 1.0)
            for k, (body, sxf, ops, prim, base, p) in enumerate(flat):
                set_pose(ops, rel[k], t)
                if touched[p]:
                    color(prim, [(1 - a[p]) * base[i] + a[p] * _FORCE_COLOR[i] for i in range(3)], t)
        return stage

    def _author_hallway(self, stage, h):
        from scenes_usd.usd_io import _COLORS

        UsdGeom = _usdgeom()
        UsdGeom.Xform.Define(stage, "/World/Hallway")
        lay = h["layout"]
        H, W = lay.occupancy.shape
        res = float(lay.resolution_m)
        ox, oy = (float(v) for v in lay.grid_origin_xy)
        _cube(stage, "/World/Hallway/floor", (ox + W * res / 2, oy + H * res / 2, -_FLOOR_THICKNESS_M / 2), 0.0,
              (W * res, H * res, _FLOOR_THICKNESS_M), _COLORS["floor"])
        kinds = list(lay.box_kinds)
        for b, (pose, half) in enumerate(zip(h["box_pose"], h["box_half"])):
            if half[0] <= 0.0:                 # unused slot (parked below the floor in the sim)
                continue
            kind = kinds[b] if b < len(kinds) else "wall"
            _cube(stage, f"/World/Hallway/{kind}_{b:02d}", (pose[0], pose[1], half[2]), math.degrees(pose[2]),
                  (2 * half[0], 2 * half[1], 2 * half[2]), _COLORS.get(kind, _COLORS["wall"]))

    def _author_robot(self, stage, h, pose_ops, color):
        from pxr import Sdf

        UsdGeom = _usdgeom()
        robot = UsdGeom.Xform.Define(stage, "/World/Robot")
        ops = pose_ops(robot)
        b0 = h["body_start"]
        rc = self.env.cfg.robot
        for k, s in enumerate(h["shapes_of"][b0]):
            name = "base" if k == 0 else f"shape{k}"
            g, g_ops = _shape_gprim(stage, f"/World/Robot/{name}", int(h["shape_type"][s]), h["shape_scale"][s])
            _set_pose(g_ops, h["shape_xform"][s].astype(np.float64))
            color(g.GetPrim(), _ROBOT_COLOR)
        _cube(stage, "/World/Robot/front", (0.8 * rc.radius_m, 0.0, rc.height_m / 2 + 0.02), 0.0,
              (0.15, 0.06, 0.04), (0.1, 0.1, 0.1))
        prim = robot.GetPrim()
        peak = prim.CreateAttribute("warpcrowd:peakForceN", Sdf.ValueTypeNames.Float, custom=True)
        action = prim.CreateAttribute("warpcrowd:action", Sdf.ValueTypeNames.Float3, custom=True)
        return ops, peak, action

    def _author_pedestrians(self, stage, h, pose_ops, color):
        from pxr import Sdf

        UsdGeom = _usdgeom()
        UsdGeom.Xform.Define(stage, "/World/Pedestrians")
        b0 = h["body_start"]
        P = self.env.world.max_peds
        names = ("torso", "legR", "legL")   # bodies 1+3p, 2+3p (side -1), 3+3p (side +1), see CrowdWorld
        out = []
        for p in range(P):
            root = UsdGeom.Xform.Define(stage, f"/World/Pedestrians/{ped_name(p)}")
            root_ops = pose_ops(root)
            vis = root.CreateVisibilityAttr()
            force = root.GetPrim().CreateAttribute("warpcrowd:peakForceN", Sdf.ValueTypeNames.Float, custom=True)
            flags = int(h["ped_flags"][p])
            base = _PED_STANDING_COLOR if flags & 1 else (_PED_INATTENTIVE_COLOR if flags & 2 else _PED_COLOR)
            parts = []
            for k in range(3):
                body = 1 + 3 * p + k
                for j, s in enumerate(h["shapes_of"][b0 + body]):
                    nm = names[k] if j == 0 else f"{names[k]}{j}"
                    g, g_ops = _shape_gprim(stage, f"/World/Pedestrians/{ped_name(p)}/{nm}",
                                            int(h["shape_type"][s]), h["shape_scale"][s])
                    parts.append((body, h["shape_xform"][s].astype(np.float64), g_ops, g.GetPrim(), base))
            out.append((root_ops, vis, force, parts))
        return out

    def _author_goal_and_path(self, stage, h, color):
        from pxr import Gf, Vt

        UsdGeom = _usdgeom()
        r = float(self.env.cfg.task.goal_radius_m)
        goal = UsdGeom.Cylinder.Define(stage, "/World/Goal")
        goal.CreateRadiusAttr(r)
        goal.CreateHeightAttr(0.02)
        goal.CreateAxisAttr(UsdGeom.Tokens.z)
        goal.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-r, -r, -0.01), Gf.Vec3f(r, r, 0.01)]))
        goal.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(float(h["goal_xy"][0]),
                                                                          float(h["goal_xy"][1]), 0.01))
        color(goal.GetPrim(), _GOAL_COLOR)
        goal.CreateDisplayOpacityAttr(Vt.FloatArray([0.6]))
        pts = np.concatenate([h["path_xy"], np.full((len(h["path_xy"]), 1), 0.02)], axis=1)
        curve = UsdGeom.BasisCurves.Define(stage, "/World/Path")
        curve.CreateTypeAttr(UsdGeom.Tokens.linear)
        curve.CreateCurveVertexCountsAttr(Vt.IntArray([len(pts)]))
        curve.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, q)) for q in pts]))
        width = 0.04
        curve.CreateWidthsAttr(Vt.FloatArray([width]))
        curve.SetWidthsInterpolation(UsdGeom.Tokens.constant)
        lo, hi = pts.min(axis=0) - width / 2, pts.max(axis=0) + width / 2
        curve.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
        color(curve.GetPrim(), _PATH_COLOR)


def ped_name(p: int) -> str:
    """Prim name of pedestrian slot ``p`` (matches the model's labels ``pedPP_torso``, ...)."""
    return f"ped{p:02d}"


def _usdgeom():
    from pxr import UsdGeom
    return UsdGeom


def _quat_mul(a, b):
    """Hamilton product of (..., 4) quaternions in (x, y, z, w) order."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def _quat_rotate(q, v):
    """Rotate (..., 3) vectors by (..., 4) unit quaternions (x, y, z, w)."""
    u, w = q[..., :3], q[..., 3:4]
    return (2.0 * np.sum(u * v, axis=-1, keepdims=True) * u + (w * w - np.sum(u * u, axis=-1, keepdims=True)) * v
            + 2.0 * w * np.cross(u, v))


def _relative(root7, body7, shape7) -> np.ndarray:
    """Pose (..., 7) (x, y, z, qx, qy, qz, qw) of ``body * shape`` in the frame of ``root``, double precision.

    Quaternions are normalised first (the sim's float32 ones have |q| = 1 +- 1e-7)."""
    root7, body7, shape7 = (np.asarray(x, np.float64) for x in (root7, body7, shape7))
    unit = lambda q: q / np.linalg.norm(q, axis=-1, keepdims=True)  # noqa: E731
    rq, bq, sq = unit(root7[..., 3:7]), unit(body7[..., 3:7]), unit(shape7[..., 3:7])
    rq_inv = rq * np.array([-1.0, -1.0, -1.0, 1.0])
    world_pos = body7[..., :3] + _quat_rotate(bq, shape7[..., :3])
    q = unit(_quat_mul(rq_inv, _quat_mul(bq, sq)))
    return np.concatenate([_quat_rotate(rq_inv, world_pos - root7[..., :3]), q], axis=-1)


def _cube(stage, path, translate, yaw_deg, size_xyz, rgb):
    from pxr import Gf, UsdGeom, Vt

    cube = UsdGeom.Cube.Define(stage, path)
    cube.CreateSizeAttr(1.0)
    cube.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-0.5), Gf.Vec3f(0.5)]))
    cube.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, translate)))
    cube.AddRotateZOp(UsdGeom.XformOp.PrecisionDouble).Set(float(yaw_deg))
    cube.AddScaleOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, size_xyz)))
    cube.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, rgb))]))
    return cube


def _shape_gprim(stage, path, geo_type: int, scale):
    """A USD gprim for a Newton shape (capsule / cylinder along local Z, box, sphere) with its extent."""
    import newton
    from pxr import Gf, UsdGeom, Vt

    G = newton.GeoType
    s = [float(v) for v in scale]
    if geo_type == int(G.CAPSULE):
        r, hh = s[0], s[1]
        g = UsdGeom.Capsule.Define(stage, path)
        g.CreateRadiusAttr(r)
        g.CreateHeightAttr(2 * hh)
        g.CreateAxisAttr(UsdGeom.Tokens.z)
        lo, hi = (-r, -r, -hh - r), (r, r, hh + r)
    elif geo_type == int(G.CYLINDER):
        r, hh = s[0], s[1]
        g = UsdGeom.Cylinder.Define(stage, path)
        g.CreateRadiusAttr(r)
        g.CreateHeightAttr(2 * hh)
        g.CreateAxisAttr(UsdGeom.Tokens.z)
        lo, hi = (-r, -r, -hh), (r, r, hh)
    elif geo_type == int(G.SPHERE):
        r = s[0]
        g = UsdGeom.Sphere.Define(stage, path)
        g.CreateRadiusAttr(r)
        lo, hi = (-r, -r, -r), (r, r, r)
    elif geo_type == int(G.BOX):
        g = UsdGeom.Cube.Define(stage, path)
        g.CreateSizeAttr(2.0)
        box_half = Gf.Vec3d(*s)
        lo, hi = (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)
    else:
        raise RecordingError(f"{path}: shape type {geo_type} has no USD gprim in the recorder")
    g.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo), Gf.Vec3f(*hi)]))
    # pose ops first (added by the caller), then a box's half extents as a scale (applied first to points)
    ops = (g.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble), g.AddOrientOp(UsdGeom.XformOp.PrecisionDouble))
    if geo_type == int(G.BOX):
        g.AddScaleOp(UsdGeom.XformOp.PrecisionDouble).Set(box_half)
    return g, ops


def _set_pose(ops, q7, time=None):
    """Write a (x, y, z, qx, qy, qz, qw) pose into (translate, orient) ops, at ``time`` (None: default value)."""
    from pxr import Gf, Usd

    t = Usd.TimeCode.Default() if time is None else time
    ops[0].Set(Gf.Vec3d(float(q7[0]), float(q7[1]), float(q7[2])), t)
    ops[1].Set(Gf.Quatd(float(q7[6]), float(q7[3]), float(q7[4]), float(q7[5])), t)


# ------------------------------------------------------------------------------------------------ depth


class DepthRecorder:
    """Collect what the robot of world ``world_index`` sees through camera ``camera`` and save it.

    Args:
        env: the environment (``WarpCrowdEnv``).
        world_index: which world.
        path: ``.npz`` output, written by ``close()`` atomically.
        camera: camera name (``"front"``, or an extra camera of ``CameraConfig.extra_cameras``) or index.
        png: PNG strip path (default: ``path`` with ``.png``); False for none.
        max_panels: the strip shows every k-th frame, k chosen so that at most this many panels appear.
        max_frames: stop recording after this many frames (None: no bound).

    ``record(step)`` reads the frame the policy gets with the observations now (rendered after the last
    physics step). Frames of the next episode (the world was reset) are not recorded: the recording ends.

    The ``.npz`` holds ``frames`` (T, H, W) float32 noisy z-depth [m] as the robot sees it (0 = invalid),
    ``frames_clean`` (T, H, W) gated noise-free z-depth [m], ``history_newest`` (T, H, W) the newest frame of
    the normalised history (z / max_range), ``steps`` (T,), ``time_s`` (T,), ``robot_pose`` (T, 3) (x, y, yaw),
    ``intrinsics`` (3, 3) pinhole K [px] (u right, v down, row 0 at the top), ``width``, ``height``,
    ``hfov_deg``, ``vfov_deg``, ``min_range_m``, ``max_range_m``, ``camera``, ``camera_mount`` (forward,
    left, height [m], yaw offset, pitch down [rad]), ``world_index``, ``fps``.
    """

    def __init__(self, env, world_index: int = 0, *, path, camera: str | int = "front", png=None,
                 max_panels: int = 10, max_frames: int | None = None):
        self.env = env
        self.world_index = _world_index(env, world_index)
        self.path = Path(path)
        if self.path.suffix.lower() != ".npz":
            raise RecordingError(f"depth output {str(path)!r} must end with .npz")
        self.png = None if png is False else Path(png) if png is not None else self.path.with_suffix(".png")
        sensor = env.depth
        names = sensor.rig.names
        if isinstance(camera, str):
            if camera not in names:
                raise RecordingError(f"camera {camera!r} is not on this robot; cameras: {list(names)}")
            self.cam = names.index(camera)
        else:
            if not 0 <= int(camera) < len(names):
                raise RecordingError(f"camera index {camera!r} is out of range; allowed [0, {len(names) - 1}]")
            self.cam = int(camera)
        if max_panels < 1:
            raise RecordingError(f"max_panels={max_panels} must be >= 1")
        self.max_panels = int(max_panels)
        self.max_frames = max_frames
        self.view = self.world_index * sensor.num_cams + self.cam
        self.frames: list[np.ndarray] = []
        self.frames_clean: list[np.ndarray] = []
        self.history_newest: list[np.ndarray] = []
        self.steps: list[int] = []
        self.poses: list[np.ndarray] = []
        self.ended = False
        self.closed = False
        self._reset_count = None

    def record(self, step: int | None = None) -> bool:
        """Store the current frame as ``step`` (default: the next index). False once the recording ended."""
        if self.closed:
            raise RecordingError("record() after close()")
        if self.ended or (self.max_frames is not None and len(self.frames) >= self.max_frames):
            return False
        env, w = self.env, self.world_index
        rc = int(_host(env.world.reset_count)[w])
        if self._reset_count is None:
            self._reset_count = rc
        elif rc != self._reset_count:
            self.ended = True                 # the world was reset: this frame is the next episode's
            return False
        s = env.depth
        C, K = s.num_cams, s.cfg.history
        self.frames.append(s.noisy_depth_m[self.view].numpy().astype(np.float32).copy())
        self.frames_clean.append(s.depth_m[self.view].numpy().astype(np.float32).copy())
        self.history_newest.append(_host(s.history[w, (K - 1) * C + self.cam]).astype(np.float32).copy())
        pose, _ = env.robot_pose()
        self.poses.append(_host(pose[w]).astype(np.float32))
        t = len(self.steps) if step is None else int(step)
        self.steps.append(t)
        return True

    def arrays(self) -> dict:
        """What ``close()`` writes, as a dict of numpy arrays."""
        s = self.env.depth
        rig, cfg = s.rig, s.cfg
        m = rig.mounts[self.cam]
        H, W = cfg.height_px, cfg.width_px
        stack = (lambda xs: np.stack(xs).astype(np.float32)) if self.frames else \
            (lambda xs: np.zeros((0, H, W), np.float32))
        fps = float(self.env.cfg.physics.control_hz)
        return dict(
            frames=stack(self.frames), frames_clean=stack(self.frames_clean), history_newest=stack(self.history_newest),
            steps=np.asarray(self.steps, np.int64), time_s=np.asarray(self.steps, np.float64) / fps,
            robot_pose=np.asarray(self.poses, np.float32).reshape(-1, 3), intrinsics=rig.intrinsics,
            width=np.int64(W), height=np.int64(H), hfov_deg=np.float64(cfg.hfov_deg), vfov_deg=np.float64(cfg.vfov_deg),
            min_range_m=np.float64(cfg.min_range_m), max_range_m=np.float64(cfg.max_range_m),
            noise_std_m_per_m2=np.float64(cfg.noise_std_m_per_m2), dropout_prob=np.float64(cfg.dropout_prob),
            camera=np.array(m.name), camera_mount=np.array([m.forward_m, m.left_m, m.height_m, m.yaw_offset_rad,
                                                            m.pitch_down_rad], np.float64),
            world_index=np.int64(self.world_index), fps=np.float64(fps),
        )

    def close(self) -> Path | None:
        """Write the ``.npz`` (and the PNG strip) atomically. Returns the npz path (None if nothing recorded)."""
        if self.closed:
            return self.path if self.frames else None
        self.closed = True
        if not self.frames:
            return None
        data = self.arrays()
        tmp = _atomic_target(self.path, ".npz")
        try:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **data)
            _replace(tmp, self.path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        if self.png is not None:
            save_depth_strip(data["frames"], data["steps"], self.png, max_range_m=float(data["max_range_m"]),
                             fps=float(data["fps"]), max_panels=self.max_panels, title=f"world {self.world_index}, "
                             f"camera {data['camera']}: z-depth as the robot sees it (black = invalid)")
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def strip_indices(num_frames: int, max_panels: int) -> np.ndarray:
    """Indices of the frames a strip shows: every k-th, k = ceil(T / max_panels), starting at 0."""
    k = max(1, math.ceil(num_frames / max(1, max_panels)))
    return np.arange(0, num_frames, k)


def save_depth_strip(frames: np.ndarray, steps, path, *, max_range_m: float, fps: float = 10.0,
                     max_panels: int = 10, title: str | None = None) -> Path:
    """Every k-th depth frame side by side (turbo colormap, near = red, invalid = black), written atomically."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    idx = strip_indices(len(frames), max_panels)
    H, W = frames.shape[1:]
    n = max(1, len(idx))
    panel_w = 2.2
    fig = Figure(figsize=(panel_w * n + 1.0, panel_w * H / W + 0.9), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n, squeeze=False)[0]
    cmap = colormaps["turbo_r"].with_extremes(bad="black")
    im = None
    for ax, i in zip(axes, idx):
        img = np.ma.masked_less_equal(frames[i], 0.0)
        im = ax.imshow(img, cmap=cmap, vmin=0.0, vmax=max_range_m, interpolation="nearest")
        ax.set_title(f"step {int(steps[i])} ({int(steps[i]) / fps:.1f} s)", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    if im is not None:
        fig.colorbar(im, ax=list(axes), fraction=0.02, pad=0.01, shrink=0.9).set_label("z-depth [m]", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    tmp = _atomic_target(path, ".png")
    try:
        fig.savefig(tmp, format="png", bbox_inches="tight", pad_inches=0.05)
        _replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


__all__ = ["UsdRolloutRecorder", "DepthRecorder", "PreResetTap", "RecordingError", "check_stage", "ped_name",
           "save_depth_strip", "strip_indices"]
