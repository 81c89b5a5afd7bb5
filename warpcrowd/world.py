"""World assembly: one Newton model holding N worlds (robot, pedestrian slots, static box slots).

``CrowdWorld`` owns the model, the two states, the collision pipeline, the XPBD solver and every device
array of the crowd and the robot. ``step(actions)`` advances one control step (default 40 substeps at
400 Hz) with kernels only: no host synchronisation and no Python loop over worlds or pedestrians.
``reset(mask)`` redraws hallway, start/goal and crowd of the masked worlds on the device.

Per world, in model order: body 0 is the robot; pedestrian p owns bodies 1 + 3p (torso, on a planar
root with soft lean), 2 + 3p and 3 + 3p (legs, on soft two-axis hips). Shapes follow the bodies, then the
``scene.max_boxes`` static box slots. A visible, non-colliding ground plane is shared by all worlds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

import newton
from kernels import contact as kcontact
from kernels import control as kcontrol
from kernels import crowd as kcrowd
from kernels import resets as kresets
from warpcrowd.config import ConfigError, WarpCrowdConfig
from warpcrowd.planner import inflate

Dof = newton.ModelBuilder.JointDofConfig
ShapeCfg = newton.ModelBuilder.ShapeConfig
_I = wp.quat_identity()

SPAWN_SPACING_M = 0.45          # hexagonal spawn lattice pitch -> geometric limit 5.7 persons/m^2
SPAWN_CLEARANCE_M = 0.25        # lattice points keep this far from walls (person radius + margin)
PED_FOOTPRINT_RADIUS_M = kcrowd.PED_FOOTPRINT_RADIUS_M   # social-force body radius of a person
MAX_SPAWN_DENSITY_PPM2 = 1.0 / (SPAWN_SPACING_M**2 * math.sqrt(3) / 2)


@dataclass
class PedestrianGeometry:
    """Derived capsule dimensions [m] and masses [kg] of one pedestrian (see PedestrianBodyConfig)."""

    torso_radius: float
    torso_half_height: float
    torso_offset_z: float
    leg_radius: float
    leg_half_height: float
    leg_offset_z: float
    torso_density: float
    leg_density: float
    knee_height: float

    @staticmethod
    def from_config(c) -> "PedestrianGeometry":
        leg_len = c.hip_height_m - 0.02               # feet clear the floor by 2 cm (planar root)
        leg_hh = max(leg_len / 2 - c.leg_radius_m, 0.01)
        def cap_vol(r, hh):
            return math.pi * r * r * 2 * hh + 4.0 / 3.0 * math.pi * r**3
        # Winter (2009) Table 4.1: each leg 16.1 % of body mass, trunk + head + arms the rest
        leg_mass = 0.161 * c.mass_kg
        torso_mass = c.mass_kg - 2 * leg_mass
        return PedestrianGeometry(
            torso_radius=c.torso_radius_m, torso_half_height=c.torso_half_height_m,
            torso_offset_z=c.torso_radius_m + c.torso_half_height_m,
            leg_radius=c.leg_radius_m, leg_half_height=leg_hh, leg_offset_z=-(leg_hh + c.leg_radius_m),
            torso_density=torso_mass / cap_vol(c.torso_radius_m, c.torso_half_height_m),
            leg_density=leg_mass / cap_vol(c.leg_radius_m, leg_hh),
            knee_height=0.54 * c.hip_height_m,         # knee ~0.285 stature, hip ~0.53 stature (Winter)
        )


def hex_lattice_candidates(occupancy: np.ndarray, origin_xy, resolution_m: float,
                           spacing_m: float = SPAWN_SPACING_M, clearance_m: float = SPAWN_CLEARANCE_M):
    """Points of a hexagonal lattice that lie on free cells at least ``clearance_m`` from blocked ones."""
    # hallway grids have a blocked border, so treating cells outside the grid as free changes nothing here
    blocked = inflate(occupancy, int(math.ceil(clearance_m / resolution_m)))
    H, W = blocked.shape
    x0, y0 = float(origin_xy[0]), float(origin_xy[1])
    pts = []
    row_h = spacing_m * math.sqrt(3) / 2
    for k, y in enumerate(np.arange(y0 + row_h / 2, y0 + H * resolution_m, row_h)):
        off = 0.5 * spacing_m if k % 2 else 0.0
        for x in np.arange(x0 + spacing_m / 2 + off, x0 + W * resolution_m, spacing_m):
            c, rr = int((x - x0) / resolution_m), int((y - y0) / resolution_m)
            if 0 <= rr < H and 0 <= c < W and not blocked[rr, c]:
                pts.append((x, y))
    return np.asarray(pts, dtype=np.float32).reshape(-1, 2)


class CrowdWorld:
    """N batched worlds of one robot and a crowd in hallways read from USD stages."""

    def __init__(self, cfg: WarpCrowdConfig, layouts, episodes, device: str):
        self.cfg = cfg
        self.device = device
        self.num_worlds = cfg.num_envs
        self.max_peds = cfg.crowd.max_pedestrians
        self.max_boxes = B = cfg.scene.max_boxes
        self.layouts = layouts
        self.episodes = episodes
        self.geom = PedestrianGeometry.from_config(cfg.pedestrian)
        phys = cfg.physics
        self.substeps_per_control = phys.substeps_per_control_step
        self.collide_every = phys.substeps
        self.dt = phys.dt_substep_s
        for lay in layouts:
            if len(lay.boxes) > B:
                raise ConfigError(f"scene.max_boxes={B} is too small: layout {lay.name!r} has "
                                  f"{len(lay.boxes)} boxes; allowed >= {len(lay.boxes)}")
        self._graph = None      # CUDA graph of one control step's physics (captured on the 2nd step)
        self._warm = False
        self._build_model()
        self._alloc_state()
        self._upload_bank()

    # ---------------------------------------------------------------- model
    def _build_model(self):
        cfg, g, P, B = self.cfg, self.geom, self.max_peds, self.max_boxes
        rc, pc = cfg.robot, cfg.pedestrian
        env = newton.ModelBuilder()
        env.rigid_gap = 0.02
        # robot: round base on a planar root (x, y free; yaw free); the drive is our PD wrench
        robot = env.add_link(xform=wp.transform((0.0, 0.0, rc.height_m / 2), _I), label="robot")
        env.add_shape_cylinder(robot, radius=rc.radius_m, half_height=rc.height_m / 2,
                               cfg=ShapeCfg(density=rc.mass_kg / (math.pi * rc.radius_m**2 * rc.height_m),
                                            collision_group=0), label="robot_base")
        j = env.add_joint_d6(-1, robot, parent_xform=wp.transform((0.0, 0.0, rc.height_m / 2), _I),
                             linear_axes=[Dof(axis=newton.Axis.X), Dof(axis=newton.Axis.Y)],
                             angular_axes=[Dof(axis=newton.Axis.Z)], label="robot_root")
        env.add_articulation([j], label="robot")
        lim = pc.hip_limit_rad
        for k in range(P):
            grp = -(k + 1)              # a person's parts never collide with each other
            torso = env.add_link(xform=wp.transform((100.0 + 2 * k, 0.0, -50.0), _I), label=f"ped{k:02d}_torso")
            env.add_shape_capsule(torso, xform=wp.transform((0.0, 0.0, g.torso_offset_z), _I),
                                  radius=g.torso_radius, half_height=g.torso_half_height,
                                  cfg=ShapeCfg(density=g.torso_density, mu=0.5, collision_group=grp),
                                  label=f"ped{k:02d}_torso")
            lean = dict(target_ke=pc.lean_stiffness_Nm_per_rad, target_kd=pc.lean_damping_Nms_per_rad,
                        limit_lower=-lim, limit_upper=lim)
            js = [env.add_joint_d6(-1, torso, parent_xform=wp.transform((0.0, 0.0, -50.0), _I),
                                   linear_axes=[Dof(axis=newton.Axis.X), Dof(axis=newton.Axis.Y)],
                                   angular_axes=[Dof(axis=newton.Axis.X, **lean), Dof(axis=newton.Axis.Y, **lean),
                                                 Dof(axis=newton.Axis.Z)], label=f"ped{k:02d}_root")]
            hip = dict(target_ke=pc.hip_stiffness_Nm_per_rad, target_kd=pc.hip_damping_Nms_per_rad,
                       limit_lower=-lim, limit_upper=lim)
            for side in (-1.0, 1.0):
                leg = env.add_link(xform=wp.transform((100.0 + 2 * k, pc.hip_offset_m * side, -50.0), _I),
                                   label=f"ped{k:02d}_leg{'L' if side > 0 else 'R'}")
                env.add_shape_capsule(leg, xform=wp.transform((0.0, 0.0, g.leg_offset_z), _I),
                                      radius=g.leg_radius, half_height=g.leg_half_height,
                                      cfg=ShapeCfg(density=g.leg_density, mu=0.5, collision_group=grp),
                                      label=f"ped{k:02d}_leg{'L' if side > 0 else 'R'}")
                js.append(env.add_joint_d6(torso, leg, parent_xform=wp.transform((0.0, pc.hip_offset_m * side, 0.0), _I),
                                           angular_axes=[Dof(axis=newton.Axis.X, **hip), Dof(axis=newton.Axis.Y, **hip)],
                                           label=f"ped{k:02d}_hip{'L' if side > 0 else 'R'}"))
            env.add_articulation(js, label=f"ped{k:02d}")
        for b in range(B):              # static box slots, rewritten at every reset
            env.add_shape_box(-1, xform=wp.transform((0.0, 0.0, -100.0 - b), _I), hx=0.01, hy=0.01, hz=0.01,
                              cfg=ShapeCfg(collision_group=1, mu=0.5), label=f"box{b:02d}")
        scene = newton.ModelBuilder()
        scene.replicate(env, copy_count=self.num_worlds)
        scene.add_ground_plane(cfg=ShapeCfg(has_shape_collision=False, has_particle_collision=False,
                                            collision_group=0))
        self.model = model = scene.finalize(device=self.device)
        self.bodies_per_world = 1 + 3 * P
        self.shapes_per_world = 1 + 3 * P + B
        bws = model.body_world_start.numpy()[: self.num_worlds]
        jws = model.joint_world_start.numpy()[: self.num_worlds]
        sws = model.shape_world_start.numpy()[: self.num_worlds]
        dev = self.device
        self.robot_body = wp.array(bws.astype(np.int32), dtype=wp.int32, device=dev)
        ped = bws[:, None] + 1 + 3 * np.arange(P)[None, :]
        self.ped_first_body = wp.array(ped.astype(np.int32), dtype=wp.int32, device=dev)
        self.ped_root_joint = wp.array((jws[:, None] + 1 + 3 * np.arange(P)[None, :]).astype(np.int32),
                                       dtype=wp.int32, device=dev)
        box = sws[:, None] + 1 + 3 * P + np.arange(B)[None, :]
        self.box_shape = wp.array(box.astype(np.int32), dtype=wp.int32, device=dev)
        # check the layout assumptions once (host, at build time)
        stype, sbody = model.shape_type.numpy(), model.shape_body.numpy()
        if B and not (np.all(sbody[box] == -1) and np.all(stype[box] == int(newton.GeoType.BOX))):
            raise RuntimeError("unexpected shape order after replicate: box slots are not static boxes")
        self.body_world_start = wp.array(model.body_world_start.numpy()[: self.num_worlds + 1].astype(np.int32),
                                         dtype=wp.int32, device=dev)
        self.robot_mass = float(model.body_mass.numpy()[bws[0]])
        # nominal robot mass / inertia per world, and the per-world draws of domain randomisation
        self.robot_mass0_kg = wp.array(model.body_mass.numpy()[bws], dtype=float, device=dev)
        self.robot_inertia0 = wp.array(model.body_inertia.numpy()[bws], dtype=wp.mat33, device=dev)
        self.robot_inv_mass0 = wp.array(model.body_inv_mass.numpy()[bws], dtype=float, device=dev)
        self.robot_inv_inertia0 = wp.array(model.body_inv_inertia.numpy()[bws], dtype=wp.mat33, device=dev)
        self.robot_mass_scale = wp.ones(self.num_worlds, dtype=float, device=dev)
        self.action_latency_steps = wp.zeros(self.num_worlds, dtype=wp.int32, device=dev)
        self.robot_traction_scale = wp.ones(self.num_worlds, dtype=float, device=dev)
        self.depth_noise_scale = wp.ones(self.num_worlds, dtype=float, device=dev)   # read by the DepthSensor
        self.robot_inertia_z = 0.5 * self.robot_mass * rc.radius_m**2
        self.ped_mass = pc.mass_kg
        self.social_force_params = kcrowd.params_from_config(cfg.crowd, self.ped_mass, rc.radius_m)
        self.solver = newton.solvers.SolverXPBD(model, iterations=cfg.physics.xpbd_iterations)
        # Broad phase and contact buffer by measurement (benchmarks/broad_phase.py, results/broad_phase_cpu.json):
        # SAP collides 2.2x faster than NxN here with identical contacts; the robot's contacts are our own kernel,
        # so Newton only sees person-person and person-wall contacts: at most 62 over 16 worlds x 100 steps at
        # 2.0 p/m^2 with 64 slots (mean 4.6). P + 16 per world keeps >= 16x headroom over that peak (overflow
        # would be reported by Newton's verify_buffers) and is 7x smaller than the first guess of 8P + 64.
        self.pipe = newton.CollisionPipeline(model, broad_phase="sap",
                                             rigid_contact_max=self.num_worlds * (P + 16))
        self.contacts = self.pipe.contacts()
        self.state_0, self.state_1 = model.state(), model.state()
        self.control = model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)

    # ---------------------------------------------------------------- buffers
    def _alloc_state(self):
        N, P, B, dev = self.num_worlds, self.max_peds, self.max_boxes, self.device
        z = lambda shape, dt: wp.zeros(shape, dtype=dt, device=dev)  # noqa: E731
        self.box_pose, self.box_half = z((N, B), wp.vec3), z((N, B), wp.vec3)
        self.ped_active, self.ped_flags = z((N, P), wp.int32), z((N, P), wp.int32)
        self.ped_goal, self.ped_desired_speed = z((N, P), wp.vec2), z((N, P), float)
        self.ped_stream, self.ped_lateral = z((N, P), wp.vec4), z((N, P), float)
        self.ped_direction, self.ped_drive = z((N, P), wp.int32), z((N, P), wp.spatial_vector)
        self.world_layout, self.world_episode = z(N, wp.int32), z(N, wp.int32)
        self.world_density, self.world_num_peds = z(N, float), z(N, wp.int32)
        self.world_lane_side = wp.ones(N, dtype=float, device=dev)      # +1 right-hand traffic, -1 left (per episode)
        # the episode's chance that a walker ignores the robot (crowd.inattentive_fraction[_range])
        self.world_inattentive_fraction = wp.zeros(N, dtype=float, device=dev)
        self.reset_count = z(N, wp.int32)
        self.forced_layout = wp.full(N, -1, dtype=wp.int32, device=dev)
        self.forced_episode = wp.full(N, -1, dtype=wp.int32, device=dev)
        self.forced_rng_key = wp.full(N, -1, dtype=wp.int32, device=dev)
        lo, hi = self.cfg.crowd.density_range_ppm2 or (self.cfg.crowd.density_ppm2,) * 2
        self.density_lo = wp.full(N, float(lo), dtype=float, device=dev)
        self.density_hi = wp.full(N, float(hi), dtype=float, device=dev)
        self.cmd_vel, self.cmd_yaw = z(N, wp.vec2), z(N, float)
        self.actions_clean = z((N, 3), float)
        # per control step contact accumulators and reductions
        self.ped_peak_N, self.ped_peak_region = z((N, P), float), z((N, P), wp.int32)
        self.ped_peak_dir_robot, self.ped_contact_substeps = z((N, P), wp.vec2), z((N, P), wp.int32)
        self.ped_force_now_N = z((N, P), float)
        self.robot_contact_force_N = z(N, wp.vec2)      # people's force on the robot, last substep (world xy)
        self.impulse_Ns, self.region_peak_N = z(N, float), z((N, kcontact.NUM_REGIONS), float)
        self.wall_peak_N, self.wall_impulse_Ns = z(N, float), z(N, float)
        self.peak_force_N, self.peak_ped = z(N, float), z(N, wp.int32)
        self.peak_region, self.peak_dir_robot = z(N, wp.int32), z(N, wp.vec2)
        self.num_peds_in_contact, self.contact_substeps_max = z(N, wp.int32), z(N, wp.int32)
        self.force_ratio = z(N, float)
        self.bad_world = z(N, wp.int32)
        # counters (device, read only when logging)
        self.bad_action_count, self.blowup_count, self.spawn_clamped = z(1, wp.int32), z(1, wp.int32), z(1, wp.int32)
        g = self.geom
        self.part_half_height = wp.array([g.torso_half_height, g.leg_half_height, g.leg_half_height], dtype=float, device=dev)
        self.part_radius = wp.array([g.torso_radius, g.leg_radius, g.leg_radius], dtype=float, device=dev)
        self.part_offset_z = wp.array([g.torso_offset_z, g.leg_offset_z, g.leg_offset_z], dtype=float, device=dev)
        self.region_stiffness = wp.array(kcontact.REGION_STIFFNESS_N_PER_M, dtype=float, device=dev)

    def _upload_bank(self):
        """Layouts and the cached episode table as device arrays; resets only index into them."""
        L, B, dev = len(self.layouts), self.max_boxes, self.device
        pose = np.zeros((L, B, 3), np.float32)
        half = np.zeros((L, B, 3), np.float32)
        cands, streams = [], []
        for i, lay in enumerate(self.layouts):
            bx = np.asarray(lay.boxes, np.float32)
            pose[i, : len(bx)] = bx[:, [0, 1, 4]]
            half[i, : len(bx), 0:2] = bx[:, 2:4]
            half[i, : len(bx), 2] = bx[:, 5] / 2
            cands.append(hex_lattice_candidates(lay.occupancy, lay.grid_origin_xy, lay.resolution_m))
            streams.append(np.asarray([[a[0], a[1], b[0], b[1]] for a, b in lay.stream_axes], np.float32).reshape(-1, 4))
        C = max(1, max(len(c) for c in cands))
        S = max(1, max(len(s) for s in streams))
        cand = np.zeros((L, C, 2), np.float32)
        strm = np.zeros((L, S, 4), np.float32)
        for i in range(L):
            cand[i, : len(cands[i])] = cands[i]
            strm[i, : len(streams[i])] = streams[i]
        self.num_candidates_host = np.array([len(c) for c in cands], np.int32)
        self.layout_box_pose = wp.array(pose, dtype=wp.vec3, device=dev)
        self.layout_box_half = wp.array(half, dtype=wp.vec3, device=dev)
        self.layout_free_area_host = np.array([lay.free_area_m2 for lay in self.layouts], np.float32)
        self.layout_free_area = wp.array(self.layout_free_area_host, dtype=float, device=dev)
        self.layout_candidates = wp.array(cand, dtype=wp.vec2, device=dev)
        self.layout_num_candidates = wp.array(self.num_candidates_host, dtype=wp.int32, device=dev)
        self.layout_streams = wp.array(strm, dtype=wp.vec4, device=dev)
        self.layout_num_streams = wp.array(np.array([len(s) for s in streams], np.int32), dtype=wp.int32, device=dev)
        ep = self.episodes
        self.num_episodes = int(ep.start_xy.shape[1])
        st = np.concatenate([ep.start_xy, ep.start_yaw[..., None]], axis=-1).astype(np.float32)
        self.episode_start = wp.array(st, dtype=wp.vec3, device=dev)
        self.episode_goal = wp.array(ep.goal_xy.astype(np.float32), dtype=wp.vec2, device=dev)
        Lp, E, Pm, _ = ep.path_xy.shape
        self.episode_path = wp.array(ep.path_xy.reshape(Lp * E, Pm, 2).astype(np.float32), dtype=wp.vec2, device=dev)
        self.episode_path_len = wp.array(ep.path_len.reshape(-1).astype(np.int32), dtype=wp.int32, device=dev)
        self.perm_scratch = wp.zeros((self.num_worlds, C), dtype=wp.int32, device=dev)

    # ---------------------------------------------------------------- density
    def set_density(self, lo, hi=None, worlds: np.ndarray | None = None):
        """Density range [persons/m^2] drawn at the next reset of ``worlds`` (all if None)."""
        hi = lo if hi is None else hi
        for name, v in (("density_ppm2", lo), ("density_ppm2 (upper)", hi)):
            if not (np.isfinite(v) and 0.0 <= v <= MAX_SPAWN_DENSITY_PPM2):
                raise ConfigError(f"{name}={v!r} is out of range; allowed [0, {MAX_SPAWN_DENSITY_PPM2:.2f}] "
                                  f"(the hexagonal spawn lattice's packing limit)")
        if hi < lo:
            raise ConfigError(f"density range ({lo}, {hi}) is empty; the upper bound must be >= the lower")
        lo_np, hi_np = self.density_lo.numpy(), self.density_hi.numpy()
        idx = slice(None) if worlds is None else worlds
        lo_np[idx], hi_np[idx] = lo, hi
        self.density_lo.assign(lo_np)
        self.density_hi.assign(hi_np)

    def force_episodes(self, layout=None, episode=None, rng_key=None, density=None):
        """Pin what the next reset draws, per world (host arrays of length N; -1 / None = draw as usual).

        Used by evaluation: trial k always gets the same hallway, start/goal and crowd, whatever slot it runs in.
        """
        for arr, val in ((self.forced_layout, layout), (self.forced_episode, episode), (self.forced_rng_key, rng_key)):
            if val is not None:
                v = np.asarray(val, dtype=np.int32).reshape(self.num_worlds)
                if arr is self.forced_layout and np.any(v >= len(self.layouts)):
                    raise ConfigError(f"layout id {int(v.max())} is out of range; allowed [0, {len(self.layouts) - 1}]")
                if arr is self.forced_episode and np.any(v >= self.num_episodes):
                    raise ConfigError(f"episode id {int(v.max())} is out of range; allowed [0, {self.num_episodes - 1}]")
                arr.assign(v)
        if density is not None:
            d = np.asarray(density, dtype=np.float32).reshape(self.num_worlds)
            if not np.all(np.isfinite(d)) or np.any(d < 0) or np.any(d > MAX_SPAWN_DENSITY_PPM2):
                raise ConfigError(f"density_ppm2 out of range; allowed [0, {MAX_SPAWN_DENSITY_PPM2:.2f}]")
            self.density_lo.assign(d)
            self.density_hi.assign(d)

    # ---------------------------------------------------------------- reset
    def reset(self, mask: wp.array):
        """Redraw hallway, episode and crowd of every world whose ``mask`` entry (int32) is non-zero."""
        c, pc = self.cfg, self.cfg.pedestrian
        wp.launch(kresets.reset_worlds, dim=self.num_worlds, device=self.device, inputs=[
            mask, c.seed, self.reset_count, self.forced_layout, self.forced_episode, self.forced_rng_key, self.density_lo, self.density_hi,
            self.layout_box_pose, self.layout_box_half, self.layout_free_area, self.layout_candidates,
            self.layout_num_candidates, self.layout_streams, self.layout_num_streams,
            self.episode_start, self.episode_goal, self.num_episodes,
            self.robot_body, c.robot.height_m / 2, self.ped_first_body, self.ped_root_joint, self.box_shape,
            pc.hip_height_m, pc.hip_offset_m, c.robot.radius_m + 0.6,
            c.crowd.standing_fraction, *c.crowd.inattentive_bounds, c.crowd.desired_speed_mean_mps,
            c.crowd.desired_speed_std_mps, c.crowd.desired_speed_min_mps, c.crowd.desired_speed_max_mps,
            int(c.crowd.bidirectional), c.crowd.left_traffic_prob, int(c.physics.park_kinematic), self.perm_scratch,
        ], outputs=[
            self.state_0.body_q, self.state_0.body_qd, self.model.body_flags, self.model.joint_enabled,
            self.model.joint_X_p, self.model.shape_transform,
            self.model.shape_scale, self.model.shape_collision_radius,
            self.world_layout, self.world_episode, self.world_density, self.world_num_peds,
            self.box_pose, self.box_half, self.ped_active, self.ped_flags, self.ped_goal, self.ped_desired_speed,
            self.ped_stream, self.ped_lateral, self.ped_direction, self.world_lane_side,
            self.world_inattentive_fraction, self.spawn_clamped,
            self.robot_contact_force_N,
        ])
        wp.copy(self.state_1.body_q, self.state_0.body_q)
        wp.copy(self.state_1.body_qd, self.state_0.body_qd)
        changed = newton.ModelFlags.BODY_PROPERTIES        # body_flags: parked slots KINEMATIC
        dr = c.randomization
        if dr.enabled:
            (m_lo, m_hi), (t_lo, t_hi), (n_lo, n_hi) = dr.robot_mass_scale, dr.traction_scale, dr.depth_noise_scale
            wp.launch(kresets.randomize_worlds, dim=self.num_worlds, device=self.device, inputs=[
                mask, c.seed, self.reset_count, self.forced_rng_key, self.robot_body, self.robot_mass0_kg,
                self.robot_inertia0, self.robot_inv_mass0, self.robot_inv_inertia0, float(m_lo), float(m_hi),
                float(dr.action_latency_prob), float(t_lo), float(t_hi), float(n_lo), float(n_hi),
            ], outputs=[self.model.body_mass, self.model.body_inv_mass, self.model.body_inertia,
                        self.model.body_inv_inertia, self.robot_mass_scale, self.action_latency_steps,
                        self.robot_traction_scale, self.depth_noise_scale])
            changed = changed | newton.ModelFlags.BODY_INERTIAL_PROPERTIES
        # the solver's effective inverse masses follow the flags and masses (one kernel)
        self.solver.notify_model_changed(changed)

    def reset_all(self):
        self.reset(wp.full(self.num_worlds, 1, dtype=wp.int32, device=self.device))

    # ---------------------------------------------------------------- step
    def set_actions(self, actions: wp.array):
        wp.launch(kcontrol.actions_to_command, dim=self.num_worlds, device=self.device,
                  inputs=[actions, self.state_0.body_q, self.robot_body, self.cfg.robot.max_speed_mps,
                          int(self.cfg.robot.heading_follows_motion)],
                  outputs=[self.cmd_vel, self.cmd_yaw, self.actions_clean, self.bad_action_count])

    def _crowd_drive(self, s):
        c = self.cfg.crowd
        wp.launch(kcrowd.update_goals, dim=(self.num_worlds, self.max_peds), device=self.device, inputs=[
            s.body_q, self.ped_first_body, self.ped_active, self.ped_flags, self.ped_stream, self.ped_lateral,
            self.ped_direction, c.goal_reached_radius_m, self.world_lane_side], outputs=[self.ped_goal])
        wp.launch(kcrowd.social_force, dim=(self.num_worlds, self.max_peds), device=self.device, inputs=[
            s.body_q, s.body_qd, self.ped_first_body, self.ped_active, self.ped_flags, self.ped_goal,
            self.ped_desired_speed, self.robot_body, self.box_pose, self.box_half, self.social_force_params],
            outputs=[self.ped_drive])

    def _substep_forces(self, s):
        rc = self.cfg.robot
        s.body_f.zero_()
        wp.launch(kcrowd.apply_ped_drive, dim=(self.num_worlds, self.max_peds), device=self.device,
                  inputs=[self.ped_first_body, self.ped_drive], outputs=[s.body_f])
        wp.launch(kcontrol.robot_pd_drive, dim=self.num_worlds, device=self.device, inputs=[
            s.body_q, s.body_qd, self.robot_body, self.cmd_vel, self.cmd_yaw, self.robot_mass, self.robot_inertia_z,
            rc.velocity_kp_per_s, rc.max_accel_mps2, self.robot_traction_scale, rc.heading_kp_per_s2,
            rc.heading_kd_per_s, rc.max_yaw_rate_radps, rc.max_yaw_accel_radps2, self.robot_contact_force_N,
            rc.contact_admittance_mps_per_N, rc.max_speed_mps], outputs=[s.body_f])
        self.robot_contact_force_N.zero_()               # read; the contact kernel sums this substep's
        wp.launch(kcontact.robot_person_contact, dim=(self.num_worlds, self.max_peds), device=self.device, inputs=[
            s.body_q, s.body_qd, self.model.body_com, self.robot_body, self.ped_first_body, self.ped_active,
            self.part_half_height, self.part_radius, self.part_offset_z, rc.radius_m, rc.height_m,
            rc.bumper_stiffness_N_per_m, rc.bumper_damping_Ns_per_m, self.geom.knee_height,
            self.cfg.pedestrian.hip_height_m, self.region_stiffness, self.dt,
        ], outputs=[s.body_f, self.ped_peak_N, self.ped_peak_region, self.ped_peak_dir_robot,
                    self.ped_contact_substeps, self.ped_force_now_N, self.impulse_Ns, self.region_peak_N,
                    self.robot_contact_force_N])
        wp.launch(kcontact.robot_wall_contact, dim=self.num_worlds, device=self.device, inputs=[
            s.body_q, s.body_qd, self.robot_body, self.box_pose, self.box_half, rc.radius_m,
            WALL_STIFFNESS_N_PER_M, WALL_DAMPING_NS_PER_M, self.dt,
        ], outputs=[s.body_f, self.wall_peak_N, self.wall_impulse_Ns])

    def zero_step_accumulators(self):
        for a in (self.ped_peak_N, self.ped_peak_region, self.ped_peak_dir_robot, self.ped_contact_substeps,
                  self.impulse_Ns, self.region_peak_N, self.wall_peak_N, self.wall_impulse_Ns):
            a.zero_()

    def simulate(self):
        """Advance one control step of physics.

        On CUDA (``physics.cuda_graph``) the whole step -- 40 substeps of crowd drive, robot drive, contact,
        collide and XPBD, then the contact reduction and the blow-up guard -- is captured once as a CUDA
        graph and replayed: one launch per control step instead of ~1,000.
        """
        if self._graph is not None:
            wp.capture_launch(self._graph)
            return
        want_graph = (self.cfg.physics.cuda_graph and wp.get_device(self.device).is_cuda
                      and self.substeps_per_control % 2 == 0)
        if want_graph and self._warm:
            try:
                with wp.ScopedCapture(device=self.device) as cap:
                    self._simulate_eager()
            except Exception as e:  # noqa: BLE001 - a library call that cannot be captured: run eagerly
                import warnings

                warnings.warn(f"CUDA graph capture of the physics step failed ({e}); running eagerly")
                self.cfg.physics.cuda_graph = False
                self._simulate_eager()
                return
            self._graph = cap.graph
            wp.capture_launch(self._graph)
            return
        self._simulate_eager()
        self._warm = True

    def _simulate_eager(self):
        self.zero_step_accumulators()
        for sub in range(self.substeps_per_control):
            s0, s1 = self.state_0, self.state_1
            if sub % self.collide_every == 0:
                self._crowd_drive(s0)
                self.pipe.collide(s0, self.contacts)
            self._substep_forces(s0)
            self.solver.step(s0, s1, self.control, self.contacts, self.dt)
            self.state_0, self.state_1 = s1, s0
        wp.launch(kcontact.reduce_contacts_per_world, dim=self.num_worlds, device=self.device, inputs=[
            self.ped_peak_N, self.ped_peak_region, self.ped_peak_dir_robot, self.ped_contact_substeps,
            self.cfg.contact.pain_threshold_N,
        ], outputs=[self.peak_force_N, self.peak_ped, self.peak_region, self.peak_dir_robot,
                    self.num_peds_in_contact, self.contact_substeps_max, self.force_ratio])
        if self.cfg.physics.nan_guard:
            wp.launch(kresets.detect_blowups, dim=self.num_worlds, device=self.device, inputs=[
                self.state_0.body_q, self.state_0.body_qd, self.body_world_start,
                self.cfg.physics.max_body_speed_mps], outputs=[self.bad_world, self.blowup_count])

    def step(self, actions: wp.array):
        """One control step: actions -> command -> 40 substeps of physics -> contact reduction -> guard."""
        self.set_actions(actions)
        self.simulate()


WALL_STIFFNESS_N_PER_M = 2.0e5   # robot bumper against rigid walls: stiff penalty (walls are not scored)
WALL_DAMPING_NS_PER_M = 2.0e3
