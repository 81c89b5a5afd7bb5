"""The robot's depth camera(s) with sensor noise and a per-world frame history, and the auxiliary labels.

Camera model: Intel RealSense D435 depth stream (87 x 58 deg field of view, about 0.28 m minimum and 10 m
useful maximum range), rendered at low resolution (64 x 48 by default) as an undistorted pinhole with
*non-square* pixels so that both fields of view hold: ``fx = W / (2 tan(hfov / 2))``,
``fy = H / (2 tan(vfov / 2))``, principal point at the image centre. Values are z-depth (distance along the
optical axis, as the RealSense reports), in metres; 0 marks an invalid pixel (no return, nearer than
``min_range_m``, beyond ``max_range_m``, or dropped out by the noise model).

Cameras (``CameraConfig``; views are world-major, ``view = world * num_cams + cam``):

* ``"front"`` (always, index 0): ``mount_forward_m`` ahead of the robot centre on its +x axis,
  ``mount_height_m`` above the floor, pitched down ``pitch_down_deg``, turning with the robot's yaw.
  With the defaults (0.3 m, on the rim; 0.8 m; 10 deg) the lowest ray is 39 deg down, so a point at height
  h is seen only from (0.8 - h) / tan(39 deg) ahead of the rim: a knee (0.6 m) from 0.25 m, the top of a
  0.45 m shin from 0.43 m, the floor and feet from 0.99 m (the paper's sensing failure mode).
  A pitch with ``pitch_down_deg + vfov_deg / 2 > 90`` makes the lowest rows see the robot's own top;
* ``"down"`` (optional): the same mount pitched 45 deg further down (55 deg by default; capped so that the
  lowest ray is at most vertical), which sees the floor from ~0.08 m ahead of the rim: the feet and shins
  the front camera misses;
* ``"rear"`` (optional): mounted on the back rim (``mount_forward_m`` behind the centre), same height and
  pitch, looking along the robot's -x.

Rendering uses Newton's ``SensorCamera`` (its depth-only ray-tracing megakernel over the model's shape BVH,
one view per camera, each view restricted to its own world plus the global world -1) with
``forward_depth_image`` = z-depth. ``newton.intersect_ray`` is available as ``backend="intersect_ray"``
(same results, see ``benchmarks/depth_fps.py`` for the speed of both).

Every frame ``render`` updates the model's shape BVH first. ``model.bvh_refit_shapes(state)`` recomputes the
world transforms and bounds of all shapes from ``state.body_q`` *and* ``model.shape_transform`` /
``model.shape_scale``, so moving pedestrians and static boxes rewritten at a reset are both seen on the next
frame; without it the renderer reads ``model.bvh_shape_world_transforms`` of the previous refit and sees the
old scene. A refit keeps the tree topology of ``finalize``: once pedestrians have walked (or boxes were
re-laid at resets) far from where the tree was built, traversal gets ~3x slower on CPU (measured with
shuffled pedestrians, 16 worlds x 30). So by default (``bvh_update="rebuild"``) the refit is followed by an
in-place rebuild of the hierarchy (``wp.Bvh.rebuild``: no allocation; on CUDA the LBVH rebuild is
graph-capture safe) and the per-world group roots are recomputed; it costs ~1.5 ms per 16 worlds on CPU,
about 4 % of a render.

Nothing in ``render``/``update`` synchronises with the host or allocates after construction, so they are
meant to be captured in a CUDA graph with the physics (not yet tried on a GPU; ``intersect_ray`` defines its
kernel on every call, so capture only after a first, uncaptured call).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from kernels import depth as kd
from kernels import labels as kl
from warpcrowd.config import CameraConfig, TaskConfig

CAMERA_NAMES = ("front", "down", "rear")
ROBOT_RADIUS_M = 0.30        # the world builder's robot cylinder
WALL_RAY_HEIGHT_M = 0.30     # the wall-distance label's horizontal ray


# ------------------------------------------------------------------------------------------------------
# Camera rig: intrinsics and mounts
# ------------------------------------------------------------------------------------------------------


def _quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a proper rotation matrix (Shepperd's method)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
        q[3] = (m[k, j] - m[j, k]) / s
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q)


def camera_axes(yaw_rad: float, pitch_down_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) unit vectors of a camera heading ``yaw_rad`` pitched down ``pitch_down_rad``."""
    cp, sp, cy, sy = math.cos(pitch_down_rad), math.sin(pitch_down_rad), math.cos(yaw_rad), math.sin(yaw_rad)
    forward = np.array([cp * cy, cp * sy, -sp])
    right = np.array([sy, -cy, 0.0])
    up = np.cross(right, forward)
    return forward, right, up


def mount_rotation(yaw_offset_rad: float, pitch_down_rad: float) -> np.ndarray:
    """Quaternion (x, y, z, w) taking the camera frame (-z forward, +y up, +x right) to the robot yaw frame."""
    forward, right, up = camera_axes(yaw_offset_rad, pitch_down_rad)
    return _quat_from_matrix(np.stack([right, up, -forward], axis=1))


@dataclass(frozen=True)
class CameraMount:
    name: str
    forward_m: float          # along the robot's +x from its centre
    left_m: float             # along the robot's +y
    height_m: float           # above the floor
    yaw_offset_rad: float     # heading relative to the robot's +x
    pitch_down_rad: float


class CameraRig:
    """Intrinsics shared by all cameras, and the list of mounts (index 0 is the front camera)."""

    def __init__(self, cfg: CameraConfig):
        self.cfg = cfg
        self.width = cfg.width_px
        self.height = cfg.height_px
        self.hfov_rad = math.radians(cfg.hfov_deg)
        self.vfov_rad = math.radians(cfg.vfov_deg)
        self.fx = self.width / (2.0 * math.tan(0.5 * self.hfov_rad))
        self.fy = self.height / (2.0 * math.tan(0.5 * self.vfov_rad))
        self.cx = 0.5 * self.width
        self.cy = 0.5 * self.height
        pitch = math.radians(cfg.pitch_down_deg)
        mounts = [CameraMount("front", cfg.mount_forward_m, 0.0, cfg.mount_height_m, 0.0, pitch)]
        for name in cfg.extra_cameras:
            if name == "down":
                # capped so that the lowest ray is at most vertical: beyond that it sees the robot's own top
                mounts.append(CameraMount("down", cfg.mount_forward_m, 0.0, cfg.mount_height_m, 0.0,
                                          min(pitch + math.radians(45.0), 0.5 * math.pi - 0.5 * self.vfov_rad)))
            elif name == "rear":
                mounts.append(CameraMount("rear", -cfg.mount_forward_m, 0.0, cfg.mount_height_m, math.pi, pitch))
            else:  # CameraConfig.validate() already rejects this
                raise ValueError(f"unknown camera {name!r}")
        self.mounts: tuple[CameraMount, ...] = tuple(mounts)

    @property
    def num_cams(self) -> int:
        return len(self.mounts)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.mounts)

    @property
    def yaw_offsets_rad(self) -> tuple[float, ...]:
        """Each camera's yaw in the robot frame [rad] (0 = forward), as ``heading_in_view`` takes them."""
        return tuple(m.yaw_offset_rad for m in self.mounts)

    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 pinhole matrix K [px] in the image convention (u right, v down, row 0 at the top)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def max_ray_length_m(self) -> float:
        """Longest ray that can still be within max range in z-depth (the image corner's)."""
        tx = math.tan(0.5 * self.hfov_rad)
        ty = math.tan(0.5 * self.vfov_rad)
        return self.cfg.max_range_m * math.sqrt(1.0 + tx * tx + ty * ty)

    def mount_arrays(self, device) -> tuple[wp.array, wp.array]:
        pos = np.array([[m.forward_m, m.left_m, m.height_m] for m in self.mounts], dtype=np.float32)
        rot = np.array([mount_rotation(m.yaw_offset_rad, m.pitch_down_rad) for m in self.mounts], dtype=np.float32)
        return wp.array(pos, dtype=wp.vec3, device=device), wp.array(rot, dtype=wp.quat, device=device)

    def camera_rays(self, device) -> wp.array:
        rays = wp.empty((self.height, self.width, 1, 2), dtype=wp.vec3f, device=device)
        wp.launch(kd.pinhole_rays_kernel, dim=(self.height, self.width),
                  inputs=[float(self.fx), float(self.fy), float(self.cx), float(self.cy)], outputs=[rays],
                  device=device)
        return rays

    def pixel_rays_numpy(self) -> np.ndarray:
        """(H, W, 3) camera-frame ray directions with unit forward component: (right, up, forward) coordinates,
        so a hit at z-depth z lies at z * ray. For tests and analysis."""
        u = (np.arange(self.width) + 0.5 - self.cx) / self.fx
        v = (self.cy - (np.arange(self.height) + 0.5)) / self.fy
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv, np.ones_like(uu)], axis=-1)


def heading_in_view(heading_rad, camera_yaws_rad, half_hfov_rad: float):
    """Whether a direction in the robot frame (``heading_rad``, any shape) lies within some camera's horizontal
    field of view: |wrap(heading - camera yaw)| <= hfov / 2 for a camera yaw in ``camera_yaws_rad`` (C,).
    numpy or torch alike (both arguments of one kind); used by the shield and by the evaluation's
    ``blind_motion_rate``."""
    off = (heading_rad[..., None] - camera_yaws_rad + math.pi) % (2.0 * math.pi) - math.pi
    return (abs(off) <= half_hfov_rad).any(-1)


def camera_pose(robot_x: float, robot_y: float, robot_yaw: float, mount: CameraMount) -> tuple[np.ndarray, np.ndarray]:
    """Host-side camera pose: (position [m], 3x3 rotation with columns right, up, backward) in the world."""
    c, s = math.cos(robot_yaw), math.sin(robot_yaw)
    pos = np.array([robot_x + c * mount.forward_m - s * mount.left_m,
                    robot_y + s * mount.forward_m + c * mount.left_m, mount.height_m])
    forward, right, up = camera_axes(robot_yaw + mount.yaw_offset_rad, mount.pitch_down_rad)
    return pos, np.stack([right, up, -forward], axis=1)


# ------------------------------------------------------------------------------------------------------
# Depth sensor
# ------------------------------------------------------------------------------------------------------


def update_shape_bvh(model, state, mode: str = "rebuild") -> None:
    """Update ``model``'s shape BVH (used by ``SensorCamera`` and ``newton.intersect_ray``) for ``state``.

    ``"refit"``: ``model.bvh_refit_shapes(state)``: shape world transforms from ``state.body_q``,
    ``model.shape_transform`` and ``model.shape_scale``, then bounds, topology kept. ``"rebuild"``: that, then
    the hierarchy rebuilt in place from the new bounds and the per-world group roots recomputed (no
    allocation, no host sync). ``"none"``: nothing.
    """
    if mode == "none":
        return
    model.bvh_refit_shapes(state)
    if mode == "rebuild" and model.bvh_shapes is not None:
        model.bvh_shapes.rebuild()
        roots = model.bvh_shapes_group_roots
        wp.launch(kd.bvh_group_roots_kernel, dim=roots.shape[0], inputs=[model.bvh_shapes.id], outputs=[roots],
                  device=model.device)


class DepthSensor:
    """Batched depth camera(s) of the robots in all worlds of one Newton model.

    Args:
        model: finalized Newton model (``world_count`` worlds, a ground plane in world -1 if any).
        cfg: camera configuration.
        robot_body: ``(N,)`` int32 body index of each world's robot.
        seed: noise seed (same seed and call sequence -> identical noisy frames).
        device: Warp device; defaults to the model's.
        backend: ``"sensor_camera"`` (Newton ``SensorCamera``, default) or ``"intersect_ray"``.
        bvh_update: what ``render`` does to the model's shape BVH first: ``"rebuild"`` (refit bounds, then
            rebuild the hierarchy in place; default), ``"refit"`` (bounds only, topology of ``finalize``) or
            ``"none"`` (the caller keeps the BVH current).
        noise_scale: ``(N,)`` float per-world factor on the noise std and the dropout probability, read at
            every ``update`` (the world's ``depth_noise_scale``, drawn by domain randomisation); None: all 1.

    Buffers (allocated once): ``depth_m`` (N*C, H, W) gated z-depth [m]; ``noisy_depth_m`` (N*C, H, W) after
    noise; ``history_wp`` (N, K*C, H, W) normalised frames, channel ``k*C + c``, ``k = 0`` oldest,
    ``k = K-1`` newest; ``camera_tf`` (N*C,) world camera poses.
    """

    def __init__(self, model, cfg: CameraConfig, robot_body: wp.array, seed: int = 0, device=None, *,
                 backend: str = "sensor_camera", bvh_update: str = "rebuild",
                 noise_scale: wp.array | None = None):
        self.model = model
        self.cfg = cfg
        self.device = wp.get_device(device if device is not None else model.device)
        self.rig = CameraRig(cfg)
        self.num_worlds = int(model.world_count)
        self.num_cams = self.rig.num_cams
        self.num_views = self.num_worlds * self.num_cams
        self.seed = int(seed)
        if bvh_update not in ("rebuild", "refit", "none"):
            raise ValueError(f"bvh_update={bvh_update!r}; allowed 'rebuild', 'refit', 'none'")
        self.bvh_update = bvh_update
        if robot_body.shape[0] != self.num_worlds:
            raise ValueError(f"robot_body has {robot_body.shape[0]} entries, model has {self.num_worlds} worlds")
        self.robot_body = robot_body
        H, W, C, K, N = cfg.height_px, cfg.width_px, self.num_cams, cfg.history, self.num_worlds
        dev = self.device
        if noise_scale is None:
            noise_scale = wp.ones(N, dtype=float, device=dev)
        elif noise_scale.shape[0] != N:
            raise ValueError(f"noise_scale has {noise_scale.shape[0]} entries, model has {N} worlds")
        self.noise_scale = noise_scale

        self.mount_pos, self.mount_rot = self.rig.mount_arrays(dev)
        self.camera_rays = self.rig.camera_rays(dev)
        self.camera_tf = wp.zeros(self.num_views, dtype=wp.transformf, device=dev)
        self.view_world = wp.array(np.repeat(np.arange(N, dtype=np.int32), C), dtype=wp.int32, device=dev)
        self._raw_z = wp.zeros((self.num_views, H, W), dtype=wp.float32, device=dev)
        self.depth_m = wp.zeros((self.num_views, H, W), dtype=wp.float32, device=dev)
        self.noisy_depth_m = wp.zeros((self.num_views, H, W), dtype=wp.float32, device=dev)
        self.history_wp = wp.zeros((N, K * C, H, W), dtype=wp.float32, device=dev)
        self.frame_counter = wp.zeros(N, dtype=wp.int32, device=dev)
        # Every world starts "reset": the first update fills the whole history with its frame.
        self._pending_reset = wp.ones(N, dtype=wp.int32, device=dev)
        self._history_torch = None

        if backend == "sensor_camera":
            from newton.sensors import SensorCamera

            cfg_r = SensorCamera.RenderConfig(max_distance=float(self.rig.max_ray_length_m) + 0.01,
                                              enable_particles=False, enable_textures=False,
                                              enable_ambient_lighting=False, enable_shadows=False)
            self._camera = SensorCamera(model, default_render_config=cfg_r,
                                        default_clear_data=SensorCamera.ClearData(clear_depth=0.0),
                                        load_textures=False)
        elif backend == "intersect_ray":
            n_rays = self.num_views * H * W
            self._ray_o = wp.zeros(n_rays, dtype=wp.vec3, device=dev)
            self._ray_d = wp.zeros(n_rays, dtype=wp.vec3, device=dev)
            self._ray_w = wp.zeros(n_rays, dtype=wp.int32, device=dev)
            self._ray_t = wp.zeros(n_rays, dtype=float, device=dev)
        else:
            raise ValueError(f"backend={backend!r}; allowed 'sensor_camera', 'intersect_ray'")
        self.backend = backend

    # -- poses ------------------------------------------------------------------------------------------

    def camera_transforms(self, state) -> wp.array:
        """(N*C,) world poses of all cameras (camera frame: -z forward, +y up) from ``state.body_q``."""
        wp.launch(kd.camera_transforms_kernel, dim=(self.num_worlds, self.num_cams),
                  inputs=[state.body_q, self.robot_body, self.mount_pos, self.mount_rot],
                  outputs=[self.camera_tf], device=self.device)
        return self.camera_tf

    # -- rendering --------------------------------------------------------------------------------------

    def update_bvh(self, state) -> None:
        """Bring the model's shape BVH to ``state`` (and to the current shape transforms) per ``bvh_update``."""
        update_shape_bvh(self.model, state, self.bvh_update)

    def render(self, state) -> wp.array:
        """Ray-trace all views into ``depth_m`` (N*C, H, W): gated z-depth [m], 0 = invalid. No host sync."""
        cfg, dev = self.cfg, self.device
        self.camera_transforms(state)
        self.update_bvh(state)
        if self.backend == "sensor_camera":
            self._camera.update(state, self.camera_tf, self.camera_rays, forward_depth_image=self._raw_z,
                                world_indices=self.view_world, sync_deformables=False)
            wp.launch(kd.gate_forward_depth_kernel, dim=self.depth_m.shape,
                      inputs=[self._raw_z, float(cfg.min_range_m), float(cfg.max_range_m)],
                      outputs=[self.depth_m], device=dev)
        else:
            import newton

            H, W = cfg.height_px, cfg.width_px
            wp.launch(kd.world_rays_kernel, dim=(self.num_views, H, W),
                      inputs=[self.camera_tf, self.camera_rays, self.num_cams],
                      outputs=[self._ray_o, self._ray_d, self._ray_w], device=dev)
            newton.intersect_ray(self.model, ray_origins=self._ray_o, ray_directions=self._ray_d,
                                 ray_worlds=self._ray_w, out_dist=self._ray_t)
            wp.launch(kd.ray_distance_to_gated_z_kernel, dim=self.depth_m.shape,
                      inputs=[self._ray_t, self.camera_rays, float(cfg.min_range_m), float(cfg.max_range_m)],
                      outputs=[self.depth_m], device=dev)
        return self.depth_m

    def reset(self, world_mask: wp.array) -> None:
        """Mark worlds (``world_mask[w] != 0``, int32, length >= N) whose history the next ``update`` refills
        with its new frame. No host sync."""
        wp.launch(kd.or_mask_kernel, dim=self.num_worlds, inputs=[world_mask], outputs=[self._pending_reset],
                  device=self.device)

    def update(self, state, reset_mask: wp.array | None = None) -> None:
        """Render, apply the noise model and push the frame into the history.

        ``reset_mask`` (int32, length >= N, optional) marks worlds just reset (same as calling ``reset``
        first): their K history slots all receive this frame.
        """
        cfg = self.cfg
        if reset_mask is not None:
            self.reset(reset_mask)
        self.render(state)
        wp.launch(kd.noise_and_push_history_kernel,
                  dim=(self.num_worlds, self.num_cams, cfg.height_px, cfg.width_px),
                  inputs=[self.depth_m, self.seed, self.frame_counter, float(cfg.noise_std_m_per_m2),
                          float(cfg.dropout_prob), self.noise_scale, float(cfg.min_range_m), float(cfg.max_range_m),
                          self._pending_reset],
                  outputs=[self.noisy_depth_m, self.history_wp], device=self.device)
        wp.launch(kd.end_frame_kernel, dim=self.num_worlds, inputs=[self.frame_counter, self._pending_reset],
                  device=self.device)

    @property
    def history(self):
        """(N, K*C, H, W) torch view (no copy) of the normalised history, values z / max_range in [0, 1],
        0 = invalid; channel ``k*C + c``, ``k = 0`` oldest ... ``K-1`` newest."""
        if self._history_torch is None:
            self._history_torch = wp.to_torch(self.history_wp)
        return self._history_torch

    @property
    def history_5d(self):
        """``history`` viewed as (N, K, C, H, W) (no copy)."""
        cfg = self.cfg
        return self.history.view(self.num_worlds, cfg.history, self.num_cams, cfg.height_px, cfg.width_px)

    @property
    def depth_shape(self) -> tuple[int, int, int, int]:
        """(N, K*C, H, W) of ``history``."""
        return tuple(self.history_wp.shape)


# ------------------------------------------------------------------------------------------------------
# Auxiliary labels
# ------------------------------------------------------------------------------------------------------


class AuxLabels:
    """Aux targets per world: (wall left, wall right, nearest human in view), see ``kernels/labels.py``.

    ``labels_m`` (N, 3) [m] and ``labels_norm`` (N, 3) in [0, 1] (divided by the caps); ``labels_torch`` /
    ``labels_norm_torch`` are torch views of them.
    """

    def __init__(self, num_worlds: int, camera_cfg: CameraConfig, task_cfg: TaskConfig, ped_radius_m: float,
                 device, *, robot_radius_m: float = ROBOT_RADIUS_M, ray_height_m: float = WALL_RAY_HEIGHT_M):
        self.num_worlds = int(num_worlds)
        self.device = wp.get_device(device)
        self.camera_cfg = camera_cfg
        self.task_cfg = task_cfg
        self.ped_radius_m = float(ped_radius_m)
        self.robot_radius_m = float(robot_radius_m)
        self.ray_height_m = float(ray_height_m)
        self.labels_m = wp.zeros((self.num_worlds, kl.NUM_LABELS), dtype=wp.float32, device=self.device)
        self.labels_norm = wp.zeros((self.num_worlds, kl.NUM_LABELS), dtype=wp.float32, device=self.device)
        self.robot_pose = wp.zeros(self.num_worlds, dtype=wp.vec3, device=self.device)
        self.labels_torch = wp.to_torch(self.labels_m)
        self.labels_norm_torch = wp.to_torch(self.labels_norm)

    def robot_pose_from_state(self, state, robot_body: wp.array) -> wp.array:
        """(N,) vec3 (x, y, yaw) of the robots from ``state.body_q`` into ``robot_pose``."""
        wp.launch(kd.robot_planar_pose_kernel, dim=self.num_worlds, inputs=[state.body_q, robot_body],
                  outputs=[self.robot_pose], device=self.device)
        return self.robot_pose

    def compute(self, robot_pose: wp.array, box_pose: wp.array, box_half: wp.array, ped_xy: wp.array,
                ped_active: wp.array) -> wp.array:
        """Fill ``labels_m`` / ``labels_norm``; returns ``labels_m``. Inputs as in ``kernels/labels.py``."""
        cam, task = self.camera_cfg, self.task_cfg
        wp.launch(kl.aux_labels_kernel, dim=self.num_worlds,
                  inputs=[robot_pose, box_pose, box_half, ped_xy, ped_active, self.robot_radius_m,
                          self.ray_height_m, self.ped_radius_m, float(cam.mount_forward_m),
                          math.radians(cam.hfov_deg), float(cam.max_range_m), float(task.wall_label_cap_m),
                          float(task.human_label_cap_m)],
                  outputs=[self.labels_m, self.labels_norm], device=self.device)
        return self.labels_m
