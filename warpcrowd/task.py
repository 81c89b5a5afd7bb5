"""The navigation task as an IsaacGym-like vectorised environment for rsl-rl-lib 5.5.1 (``VecEnv``).

One control step (see DESIGN.md): actions -> command kernel -> 40 substeps (crowd drive, robot PD,
compliant contact, collide, XPBD) -> contact reduction -> rewards / terminations (torch, on the device)
-> masked reset of finished worlds -> depth render into the ring buffer -> aux labels -> observations.

Episodes (as in the paper): the robot starts on the hallway's route, the goal lies 5 m ahead along it,
the path is A* on the empty map (cached per layout, see ``warpcrowd.planner``). An episode ends with a
violation (a person felt more than 130 N: failure), at the goal (success), or at the time limit
``task.episode_length_s`` (30 s; success if no violation: "stopping without a violation is a success").
Worlds whose physics blew up are reset, counted, and reported as time-outs.

Observation groups (fresh tensors each step; rsl-rl keeps references):
  depth (N, K, H, W)   normalised depth history, oldest first, 0 = invalid pixel
  state (N, 9)         robot velocity in its frame (2) [m/s], yaw rate [rad/s], previous actions (3),
                       goal distance [m], goal direction in the robot frame (cos, sin)
  waypoints (N, 2*W)   next W path points, ``waypoint_spacing_m`` apart, in the robot frame [m]
  contact (N, 6)       peak force ratio (F / 130 N), its direction in the robot frame (2), people in
                       contact / 4, impulse [N s] / 10, wall force ratio — what Bumpybot's torque-sensing
                       wheels measure
  privileged (N, 34)   critic only: 8 nearest people (robot-frame position and velocity), ratio, count
                       (the actor too with ``train.privileged_actor``: a teacher, not deployable)
  attention (N, 8)     1 where the privileged group's person (same order) ignores the robot (an inattentive
                       walker), else 0 (also an empty slot); read by the critic with ``train.critic_sees_attention``,
                       by the privileged actor and the critic with ``train.actor_sees_attention`` (not deployable)
  aux_targets (N, 3)   wall left, wall right, nearest human in view, normalised by their caps
  expert_actions (N, 3)  only with ``train.imitation_coef`` > 0: what the privileged dwa planner
                       (``train.imitation_margin_m``) commands in this state, the label of the imitation loss
"""

from __future__ import annotations

import os
import tempfile
import time

import torch
import warp as wp
from tensordict import TensorDict

from kernels.crowd import FLAG_INATTENTIVE, FLAG_STANDING
from rsl_rl.env import VecEnv
from warpcrowd import rewards as reward_terms
from warpcrowd.config import WarpCrowdConfig
from warpcrowd.constraint import ViolationMultiplier
from warpcrowd.device import resolve_device
from warpcrowd.planner import PathGeometry, build_episode_table
from warpcrowd.policy import EXPERT_ACTIONS_KEY
from warpcrowd.sensors import AuxLabels, DepthSensor
from warpcrowd.shield import SeparationShield
from warpcrowd.world import PED_FOOTPRINT_RADIUS_M, CrowdWorld

NUM_NEAREST = 8
FAR_PERSON_M = 10.0          # "privileged" slots with no person (fewer than NUM_NEAREST): at (x, y) = (10, 10) m
LOG_KEYS = ("success", "violation", "goal_reached", "timeout", "peak_force_N", "time_to_goal_s",
            "time_in_contact_s", "impulse_Ns", "density_ppm2", "density_effective_ppm2", "episode_return",
            "offset_to_traffic_side_m", "inattentive_share")
# "moving" for the side-of-path log: the steps evaluation's path_offset_m counts (BLIND_MOTION_MIN_SPEED_MPS)
OFFSET_MIN_SPEED_MPS = reward_terms.BLIND_SAFE_SPEED_MPS


def load_layouts(scene_cfg, generate_if_missing: bool = True):
    """Hallway layouts read back from USD stages (the source of truth).

    ``scene.stage_paths`` if given; otherwise ``scene.num_layouts`` stages generated with ``layout_seed``
    into ``scene.stage_dir`` (or a cache folder), written once and read back with pxr.
    """
    from scenes_usd.cache import load_layouts_cached
    from scenes_usd.generate import generate_set
    from scenes_usd.usd_io import load_layouts as read_stages, write_stage

    def read_all(paths):
        return load_layouts_cached(paths, read_stages)

    if scene_cfg.stage_paths:
        return read_all(scene_cfg.stage_paths)
    out = scene_cfg.stage_dir or os.path.join(
        os.environ.get("WARPCROWD_CACHE", os.path.join(tempfile.gettempdir(), "warpcrowd_stages")),
        f"seed{scene_cfg.layout_seed}_n{scene_cfg.num_layouts}_b{scene_cfg.max_boxes}")
    paths = [os.path.join(out, f"hallway_{i:03d}.usda") for i in range(scene_cfg.num_layouts)]
    if not all(os.path.exists(p) for p in paths):
        if not generate_if_missing:
            raise FileNotFoundError(f"hallway stages missing in {out}")
        os.makedirs(out, exist_ok=True)
        for p, lay in zip(paths, generate_set(scene_cfg.num_layouts, scene_cfg.layout_seed,
                                              max_boxes=scene_cfg.max_boxes,
                                              resolution_m=scene_cfg.grid_resolution_m)):
            tmp = f"{p}.{os.getpid()}.tmp.usda"             # per process: concurrent runs share the folder
            write_stage(lay, tmp)
            os.replace(tmp, p)
    return read_all(paths)


class WarpCrowdEnv(VecEnv):
    """``num_envs`` worlds of the contact-based crowd navigation task on one device."""

    def __init__(self, cfg: WarpCrowdConfig, layouts=None, render_depth: bool = True):
        """``render_depth=False`` skips the camera (the depth group then repeats the first frames): used to
        time the simulation alone."""
        cfg.validate()
        self.render_depth = render_depth
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        wp.init()
        self.num_envs = N = cfg.num_envs
        self.num_actions = 3
        self.step_dt = 1.0 / cfg.physics.control_hz
        self.max_episode_length = int(round(cfg.task.episode_length_s / self.step_dt))
        self.layouts = layouts if layouts is not None else load_layouts(cfg.scene)
        t0 = time.perf_counter()
        self.episodes = build_episode_table(self.layouts, episodes_per_layout=cfg.task.episodes_per_layout,
                                            goal_distance_m=cfg.task.goal_distance_m,
                                            robot_radius_m=cfg.robot.radius_m, seed=cfg.seed)
        self.planning_time_s = time.perf_counter() - t0
        self.world = CrowdWorld(cfg, self.layouts, self.episodes, self.device)
        self.depth = DepthSensor(self.world.model, cfg.camera, self.world.robot_body, seed=cfg.seed,
                                 device=self.device, noise_scale=self.world.depth_noise_scale)
        self.labels = AuxLabels(N, cfg.camera, cfg.task, PED_FOOTPRINT_RADIUS_M, self.device,
                                robot_radius_m=cfg.robot.radius_m)
        dev = self.device
        self._robot_body_idx = wp.to_torch(self.world.robot_body).long()       # static body indices
        self._ped_first_body_idx = wp.to_torch(self.world.ped_first_body).long()
        self._ped_xy = torch.zeros((N, cfg.crowd.max_pedestrians, 2), device=dev)
        self.path_geometry = PathGeometry(self)           # the path the robot is given (task.lane_offset_m)
        self._num_episodes = self.path_geometry.num_episodes
        self.episode_length_buf = torch.zeros(N, dtype=torch.long, device=dev)
        self.path_idx = torch.zeros(N, dtype=torch.long, device=dev)
        self.path_s_m = torch.zeros(N, device=dev)        # arc length along the path at the previous step [m]
        self.path_furthest_s_m = torch.zeros(N, device=dev)   # the furthest arc length reached so far [m]
        self.prev_actions = torch.zeros((N, 3), device=dev)
        self.actions = torch.zeros((N, 3), device=dev)
        self._pending_actions = torch.zeros((N, 3), device=dev)   # randomization.action_latency_prob
        self.ep = {k: torch.zeros(N, device=dev) for k in ("return", "peak_force_N", "contact_s", "impulse_Ns",
                                                           "side_offset_sum_m", "moving_steps")}
        self._log_sum = {k: torch.zeros((), device=dev) for k in LOG_KEYS}
        self._log_cnt = {k: torch.zeros((), device=dev) for k in LOG_KEYS}
        self._log_every = cfg.train.num_steps_per_env
        self._steps = 0
        self.constraint = ViolationMultiplier(cfg.constraint, dev)   # off unless constraint.multiplier_lr > 0
        self.reward_names = reward_terms.active_terms(cfg.reward) + (["violation_multiplier"]
                                                                     if self.constraint.enabled else [])
        self._reward_sum = {k: torch.zeros((), device=dev) for k in self.reward_names}
        if cfg.shield.enabled and not render_depth:
            raise ValueError("shield.enabled needs the depth camera (render_depth=True): it reads the depth history")
        self.shield = SeparationShield(cfg, N, dev) if cfg.shield.enabled else None   # off by default
        self._shield_sum = torch.zeros((), device=dev)
        self._cam_yaw = torch.tensor(self.depth.rig.yaw_offsets_rad, dtype=torch.float32, device=dev)
        self.expert = None                                # the imitation loss's labeller (train.imitation_coef)
        if cfg.train.imitation_coef > 0.0:
            from warpcrowd.baselines import make_baseline

            self.expert = make_baseline("dwa", self, margin_m=cfg.train.imitation_margin_m)
        all_mask = torch.ones(N, dtype=torch.int32, device=dev)
        self._reset_worlds(all_mask)
        self._render_and_label(all_mask)
        self._obs = self._observations(torch.zeros(N, dtype=torch.bool, device=dev))
        # the depth noise's frame numbers at which every batch of evaluation trials starts (reset_trials)
        self._trial_first_frame = wp.clone(self.depth.frame_counter)

    # ------------------------------------------------------------------ torch views
    def _tq(self):
        s = self.world.state_0
        return wp.to_torch(s.body_q), wp.to_torch(s.body_qd)

    def robot_pose(self):
        """(x, y, yaw) [m, rad] and planar velocity (vx, vy, omega) of every robot, torch (N, 3) each."""
        bq, bqd = self._tq()
        rb = self._robot_body_idx
        q = bq[rb]
        yaw = torch.atan2(2 * (q[:, 6] * q[:, 5] + q[:, 3] * q[:, 4]), 1 - 2 * (q[:, 4] ** 2 + q[:, 5] ** 2))
        v = bqd[rb]
        return torch.stack([q[:, 0], q[:, 1], yaw], 1), torch.stack([v[:, 0], v[:, 1], v[:, 5]], 1)

    def pedestrian_state(self):
        """Torso xy (N, P, 2), planar velocity (N, P, 2) and the active mask (N, P) bool."""
        bq, bqd = self._tq()
        fb = self._ped_first_body_idx
        return bq[fb][..., :2], bqd[fb][..., :2], wp.to_torch(self.world.ped_active).bool()

    def ignores_robot(self) -> torch.Tensor:
        """(N, P) bool per crowd slot: drawn as ignoring the robot (``FLAG_INATTENTIVE``; a standing person too,
        who then does not give way). What the ``attention`` group and dwa's oracle read."""
        return (wp.to_torch(self.world.ped_flags) & FLAG_INATTENTIVE) != 0

    def crowd_class_counts(self) -> dict:
        """Per world (N,), how many of the episode's people the reset drew of each crowd class, in
        ``evaluation.person_class``'s order (standing first, then inattentive, else attentive): ``num_standing``,
        ``num_inattentive`` (walkers who ignore the robot) and ``num_people``."""
        flags = wp.to_torch(self.world.ped_flags)
        active = wp.to_torch(self.world.ped_active).bool()
        standing = active & ((flags & FLAG_STANDING) != 0)
        inattentive = active & ~standing & ((flags & FLAG_INATTENTIVE) != 0)
        return {"num_standing": standing.sum(dim=1), "num_inattentive": inattentive.sum(dim=1),
                "num_people": active.sum(dim=1)}

    # ------------------------------------------------------------------ resets
    def _reset_worlds(self, mask_i32: torch.Tensor):
        mask_wp = wp.from_torch(mask_i32.contiguous(), dtype=wp.int32)
        self.world.reset(mask_wp)
        self.depth.reset(mask_wp)
        m = mask_i32.bool()
        lay = wp.to_torch(self.world.world_layout).long()
        epi = wp.to_torch(self.world.world_episode).long()
        self._episode_row = torch.where(m, lay * self._num_episodes + epi,
                                        getattr(self, "_episode_row", lay * self._num_episodes + epi))
        self.path_idx = torch.where(m, torch.zeros_like(self.path_idx), self.path_idx)
        self.path_s_m = torch.where(m, torch.zeros_like(self.path_s_m), self.path_s_m)   # spawned at the path's start
        self.path_furthest_s_m = torch.where(m, torch.zeros_like(self.path_furthest_s_m), self.path_furthest_s_m)
        self.episode_length_buf = torch.where(m, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)
        self.prev_actions = torch.where(m[:, None], torch.zeros_like(self.prev_actions), self.prev_actions)
        self._pending_actions = torch.where(m[:, None], torch.zeros_like(self._pending_actions), self._pending_actions)
        for v in self.ep.values():
            v.masked_fill_(m, 0.0)

    @torch.inference_mode()
    def reset_trials(self, layout, episode, rng_key, density):
        """Start a batch of evaluation trials: pin each world's hallway, episode, crowd draw and density
        (host arrays of length N), reset every world, and return the first observations."""
        self.world.force_episodes(layout, episode, rng_key, density)
        # The noise of a world's frame k is drawn from (seed, world, k). Numbering every batch's frames as the
        # first batch's makes a trial's noise its own: otherwise it hung on how long the batches before it ran,
        # which differs between the methods compared (until 2026-12-24 trials after the first batch of two
        # methods saw different noise; the first batch's frames are unchanged).
        wp.copy(self.depth.frame_counter, self._trial_first_frame)
        all_mask = torch.ones(self.num_envs, dtype=torch.int32, device=self.device)
        self._reset_worlds(all_mask)
        self._render_and_label(all_mask)
        self._obs = self._observations(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        return self._obs

    def set_density(self, lo: float, hi: float | None = None):
        """Density range [persons/m^2] for episodes that start from now on (a curriculum hook)."""
        self.world.set_density(lo, hi)

    # ------------------------------------------------------------------ sensing
    def _render_and_label(self, reset_mask_i32: torch.Tensor | None = None):
        if self.render_depth or not getattr(self, "_rendered_once", False):
            self.depth.update(self.world.state_0)
            self._rendered_once = True
        pose, _ = self.robot_pose()
        if self.shield is not None:                   # the pose of the frame just rendered
            self.shield.observe(pose, reset_mask_i32)
        ped_xy, _, active = self.pedestrian_state()
        self._ped_xy.copy_(ped_xy)
        self.labels.compute(wp.from_torch(pose.contiguous(), dtype=wp.vec3), self.world.box_pose,
                            self.world.box_half, wp.from_torch(self._ped_xy, dtype=wp.vec2), self.world.ped_active)

    # ------------------------------------------------------------------ path geometry
    def _path_progress(self, xy: torch.Tensor):
        """Nearest path point (index, arc length [m]) and distance to the path [m] for every world."""
        path = self.path_geometry.world_paths(self._episode_row)     # (N, Pm, 2)
        n = self.path_geometry.path_len[self._episode_row]
        d = torch.linalg.norm(path - xy[:, None, :], dim=-1)
        valid = torch.arange(path.shape[1], device=self.device)[None, :] < n[:, None]
        d = torch.where(valid, d, torch.full_like(d, 1e6))
        dist, idx = d.min(dim=1)
        s = self.path_geometry.cum[self._episode_row].gather(1, idx[:, None])[:, 0]
        return idx, s, dist, path, n

    def start_ramp_factor(self) -> torch.Tensor:
        """(N,) the factor on the velocity command at this control step of each episode: (k + 1) dt / T, capped
        at 1 (``robot.start_ramp_s`` = T; k = steps since the episode began)."""
        ramp_s = self.cfg.robot.start_ramp_s
        return ((self.episode_length_buf.float() + 1.0) * (self.step_dt / ramp_s)).clamp(max=1.0)

    # ------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        return self._obs

    @torch.inference_mode()                           # the env holds no autograd state; rsl-rl steps it so too
    def step(self, actions: torch.Tensor):
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.num_actions}), got {tuple(actions.shape)}")
        a = actions.detach().to(self.device, torch.float32).contiguous()
        w = self.world
        if self.cfg.randomization.action_latency_prob > 0.0:   # worlds drawn late act on the previous command
            late = wp.to_torch(w.action_latency_steps).bool()[:, None]
            a, self._pending_actions = torch.where(late, self._pending_actions, a).contiguous(), a
        w.set_actions(wp.from_torch(a))
        if self.cfg.robot.start_ramp_s > 0.0:        # soft start: scales the drive's velocity command in place
            wp.to_torch(w.cmd_vel).mul_(self.start_ramp_factor()[:, None])
        if self.shield is not None:                   # scales the drive's velocity command in place
            self.shield.apply(wp.to_torch(w.cmd_vel), self.robot_pose()[0], self.depth.history_5d)
            self._shield_sum += self.shield.last_active.float().mean()
        w.simulate()
        self.actions = wp.to_torch(w.actions_clean).clone()
        self.episode_length_buf += 1
        cfg = self.cfg
        pose, vel = self.robot_pose()
        idx, s, dev_m, path, n = self._path_progress(pose[:, :2])
        goal = path.gather(1, (n - 1)[:, None, None].expand(-1, 1, 2))[:, 0]
        goal_dist = torch.linalg.norm(goal - pose[:, :2], dim=-1)
        peak = wp.to_torch(w.peak_force_N)
        ratio = wp.to_torch(w.force_ratio)
        violation = peak > cfg.contact.pain_threshold_N
        reached = goal_dist < cfg.task.goal_radius_m
        timeout = self.episode_length_buf >= self.max_episode_length
        blowup = wp.to_torch(w.bad_world).bool()
        closing = course = None
        if cfg.reward.approach != 0.0 or cfg.reward.collision_course != 0.0:
            ped_xy, ped_vel, active = self.pedestrian_state()
            contact_m = cfg.robot.radius_m + PED_FOOTPRINT_RADIUS_M
            if cfg.reward.approach != 0.0:
                closing = reward_terms.closing_speed(pose[:, :2], vel[:, :2], ped_xy, active, contact_m)
            if cfg.reward.collision_course != 0.0:
                course = reward_terms.collision_course_speed(pose[:, :2], vel[:, :2], ped_xy, ped_vel, active,
                                                             contact_m)
        blind = None
        if cfg.reward.blind_motion != 0.0:
            blind = reward_terms.blind_speed(vel[:, :2], pose[:, 2], self._cam_yaw, 0.5 * self.depth.rig.hfov_rad)
        ctx = reward_terms.StepContext(progress_delta_m=(s - self.path_s_m).clamp(-1.0, 1.0),
                                       behind_furthest_m=self.path_furthest_s_m - self.path_s_m,
                                       path_distance_m=dev_m,
                                       force_ratio=ratio, violation=violation, reached=reached,
                                       actions=self.actions, prev_actions=self.prev_actions,
                                       closing_speed_mps=closing, collision_course_mps=course,
                                       blind_speed_mps=blind,
                                       path_tolerance_m=cfg.task.path_tolerance_m)
        rew, terms = reward_terms.compute(cfg.reward, ctx)
        if self.constraint.enabled:
            terms["violation_multiplier"] = self.constraint.penalty(violation)
            rew = self.constraint.scale(rew + terms["violation_multiplier"])
        rew = torch.where(blowup, torch.zeros_like(rew), rew)
        # `progress` pays this step's gain against the previous step's arc length (its terms sum to the net
        # progress); `behind_furthest` charges every step spent behind the furthest point reached (0.5 a step at
        # the defaults for a robot waiting one path point behind), which together make the reward before db712c9
        self.path_s_m = s
        self.path_furthest_s_m = torch.maximum(self.path_furthest_s_m, s)
        self.prev_actions = self.actions
        self.last_violation, self.last_reached, self.last_blowup = violation, reached & ~violation, blowup
        terminated = (violation | reached) & ~blowup
        time_outs = (timeout | blowup) & ~terminated
        dones = terminated | time_outs
        # episode statistics
        self.ep["return"] += rew
        self.ep["peak_force_N"] = torch.maximum(self.ep["peak_force_N"], peak)
        self.ep["contact_s"] += (wp.to_torch(w.num_peds_in_contact) > 0).float() * self.step_dt
        self.ep["impulse_Ns"] += wp.to_torch(w.impulse_Ns)
        # the side of its A* path the robot keeps, toward the crowd's side positive (right in right-hand traffic)
        moving = (torch.linalg.norm(vel[:, :2], dim=-1) > OFFSET_MIN_SPEED_MPS).float()
        side = -self.path_geometry.astar_offset_m(pose[:, :2], self._episode_row) * wp.to_torch(w.world_lane_side)
        self.ep["side_offset_sum_m"] += side * moving
        self.ep["moving_steps"] += moving
        for k, v in terms.items():      # a blown-up world's terms read a non-finite state: left out, like its reward
            self._reward_sum[k] += torch.where(blowup, torch.zeros_like(v), v).mean()
        self._accumulate_log(dones & ~blowup, violation, self.last_reached, timeout)
        extras = {"time_outs": time_outs, "log": self._maybe_flush_log()}
        # masked reset of finished worlds, then sense the new state
        done_i32 = dones.to(torch.int32)
        self._reset_worlds(done_i32)
        self._render_and_label(done_i32)
        self._obs = self._observations(dones)
        self._steps += 1
        return self._obs, rew, dones.long(), extras

    # ------------------------------------------------------------------ logging
    def _accumulate_log(self, done, violation, reached, timeout):
        """``reached`` excludes a violating arrival (``last_reached``); an episode ends one way only, as the
        evaluation counts it."""
        timeout = timeout & ~violation & ~reached
        d = done.float()
        vals = {"success": (~violation).float(), "violation": violation.float(), "goal_reached": reached.float(),
                "timeout": timeout.float(), "peak_force_N": self.ep["peak_force_N"],
                "time_in_contact_s": self.ep["contact_s"], "impulse_Ns": self.ep["impulse_Ns"],
                "density_ppm2": wp.to_torch(self.world.world_density),
                "density_effective_ppm2": self._effective_density(), "episode_return": self.ep["return"]}
        for k, v in vals.items():       # where, not v * d: 0 * NaN is NaN (a blown-up world's values)
            self._log_sum[k] += torch.where(done, v, torch.zeros_like(v)).sum()
            self._log_cnt[k] += d.sum()
        # Episode/inattentive_share: of the people of the finished episodes with any, the share of walkers who
        # ignore the robot (crowd.inattentive_fraction, or each episode's draw from inattentive_fraction_range)
        classes = self.crowd_class_counts()
        peopled = done & (classes["num_people"] > 0)
        share = classes["num_inattentive"].float() / classes["num_people"].clamp(min=1).float()
        self._log_sum["inattentive_share"] += torch.where(peopled, share, torch.zeros_like(share)).sum()
        self._log_cnt["inattentive_share"] += peopled.float().sum()
        # Episode/offset_to_traffic_side_m: the mean over an episode's moving steps (the evaluation reports the
        # median), over the finished episodes that moved at all
        dm = d * (self.ep["moving_steps"] > 0).float()
        mean_side = self.ep["side_offset_sum_m"] / self.ep["moving_steps"].clamp(min=1.0)
        self._log_sum["offset_to_traffic_side_m"] += torch.where(dm.bool(), mean_side, torch.zeros_like(mean_side)).sum()
        self._log_cnt["offset_to_traffic_side_m"] += dm.sum()
        t = self.episode_length_buf.float() * self.step_dt
        rd = (done & reached).float()
        self._log_sum["time_to_goal_s"] += (t * rd).sum()
        self._log_cnt["time_to_goal_s"] += rd.sum()

    def _effective_density(self) -> torch.Tensor:
        """People actually spawned / free hallway area [1/m^2] (N,): below the drawn density where a world's
        pedestrian slots (crowd.max_pedestrians) or the spawn lattice ran out (Health/spawn_clamped)."""
        w = self.world
        area = wp.to_torch(w.layout_free_area)[wp.to_torch(w.world_layout).long()]
        return wp.to_torch(w.world_num_peds).float() / area.clamp(min=1e-6)

    def _maybe_flush_log(self) -> dict:
        if (self._steps + 1) % self._log_every != 0:
            return {}
        out = {k: self._log_sum[k] / self._log_cnt[k].clamp(min=1.0) for k in LOG_KEYS}
        out.update({f"Reward/{k}": self._reward_sum[k] / self._log_every for k in self.reward_names})
        w = self.world
        out["Health/physics_blowups"] = wp.to_torch(w.blowup_count)[0].float()
        out["Health/nonfinite_actions"] = wp.to_torch(w.bad_action_count)[0].float()
        out["Health/spawn_clamped"] = wp.to_torch(w.spawn_clamped)[0].float()
        if self.constraint.enabled:                   # the dual step, from this rollout's finished episodes
            # until every world could have run a whole episode, the finished ones are the short ones (early
            # violations): their rate is biased high, so lambda waits one episode length after the env starts
            if self._steps + 1 >= self.max_episode_length:
                self.constraint.update(self._log_sum["violation"], self._log_cnt["violation"])
            out["Constraint/multiplier"] = self.constraint.value.clone()
        if self.shield is not None:                   # share of world-steps whose command the shield scaled
            out["Shield/active"] = self._shield_sum / self._log_every
            self._shield_sum.zero_()
        for k in LOG_KEYS:
            self._log_sum[k].zero_()
            self._log_cnt[k].zero_()
        for k in self.reward_names:
            self._reward_sum[k].zero_()
        return out

    # ------------------------------------------------------------------ observations
    def _observations(self, just_reset: torch.Tensor) -> TensorDict:
        cfg, w, N = self.cfg, self.world, self.num_envs
        pose, vel = self.robot_pose()
        c, sn = torch.cos(pose[:, 2]), torch.sin(pose[:, 2])

        def to_robot(v):  # world-frame vectors (..., 2) -> robot frame
            cc, ss = c.view(-1, *([1] * (v.dim() - 2))), sn.view(-1, *([1] * (v.dim() - 2)))
            return torch.stack([cc * v[..., 0] + ss * v[..., 1], -ss * v[..., 0] + cc * v[..., 1]], -1)

        idx, s, _, path, n = self._path_progress(pose[:, :2])
        goal = path.gather(1, (n - 1)[:, None, None].expand(-1, 1, 2))[:, 0]
        g = to_robot(goal - pose[:, :2])
        gd = torch.linalg.norm(g, dim=-1, keepdim=True)
        state = torch.cat([to_robot(vel[:, :2]), vel[:, 2:3], self.prev_actions, gd, g / gd.clamp(min=1e-6)], 1)
        # waypoints: path points at arc length s + k * spacing, k = 1..W
        W = cfg.task.num_waypoints
        cum = self.path_geometry.cum[self._episode_row]
        targets = s[:, None] + cfg.task.waypoint_spacing_m * torch.arange(1, W + 1, device=self.device)[None, :]
        last = (n - 1)[:, None]
        targets = torch.minimum(targets, cum.gather(1, last))
        hi = torch.minimum(torch.searchsorted(cum.contiguous(), targets.contiguous()).clamp(min=1), last.clamp(min=1))
        lo = hi - 1
        c_lo, c_hi = cum.gather(1, lo), cum.gather(1, hi)
        t = ((targets - c_lo) / (c_hi - c_lo).clamp(min=1e-6)).clamp(0.0, 1.0)[..., None]
        p_lo = path.gather(1, lo[..., None].expand(-1, -1, 2))
        p_hi = path.gather(1, hi[..., None].expand(-1, -1, 2))
        wpts = p_lo + (p_hi - p_lo) * t                             # exact arc-length interpolation
        waypoints = to_robot(wpts - pose[:, None, :2]).reshape(N, 2 * W)
        # contact sensing (zero for worlds that were just reset: their step belonged to the old episode)
        keep = (~just_reset).float()[:, None]
        thr = cfg.contact.pain_threshold_N
        contact = torch.cat([
            wp.to_torch(w.force_ratio)[:, None], wp.to_torch(w.peak_dir_robot),
            wp.to_torch(w.num_peds_in_contact).float()[:, None] / 4.0, wp.to_torch(w.impulse_Ns)[:, None] / 10.0,
            wp.to_torch(w.wall_peak_N)[:, None] / thr], 1) * keep
        # privileged: nearest people in the robot frame
        pxy, pv, active = self.pedestrian_state()
        rel = pxy - pose[:, None, :2]
        dist = torch.where(active, torch.linalg.norm(rel, dim=-1), torch.full(active.shape, 1e3, device=self.device))
        k = min(NUM_NEAREST, dist.shape[1])
        nd, ni = torch.topk(dist, k, dim=1, largest=False)
        nrel = to_robot(rel.gather(1, ni[..., None].expand(-1, -1, 2)))
        nvel = to_robot(pv.gather(1, ni[..., None].expand(-1, -1, 2)))
        far = (nd > 50.0)[..., None]
        nrel = torch.where(far, torch.full_like(nrel, FAR_PERSON_M), nrel)
        nvel = torch.where(far, torch.zeros_like(nvel), nvel)
        priv = torch.cat([nrel, nvel], -1).reshape(N, -1)
        if k < NUM_NEAREST:
            priv = torch.cat([priv, torch.zeros(N, 4 * (NUM_NEAREST - k), device=self.device)], 1)
        priv = torch.cat([priv, contact[:, :1], contact[:, 3:4]], 1)
        attention = torch.where(far[..., 0], False, self.ignores_robot().gather(1, ni)).float()
        if k < NUM_NEAREST:
            attention = torch.cat([attention, torch.zeros(N, NUM_NEAREST - k, device=self.device)], 1)
        groups = {
            "depth": self.depth.history.clone(),
            "state": state, "waypoints": waypoints, "contact": contact, "privileged": priv, "attention": attention,
            "aux_targets": self.labels.labels_norm_torch.clone(),
        }
        if self.expert is not None:
            groups[EXPERT_ACTIONS_KEY] = self.expert()
        return TensorDict(groups, batch_size=[N], device=self.device)

    # ------------------------------------------------------------------ convenience
    @property
    def unwrapped(self):
        return self

    def close(self) -> None:
        """Nothing to release (the Warp arrays go with the object); here so that every environment
        ``make_env`` returns, this one and :class:`warpcrowd.sharded.ShardedEnv`, closes the same way."""

    def health_counters(self) -> dict:
        """Host copies of the device counters (a sync; for logs and reports, not the hot path)."""
        w = self.world
        return {"physics_blowups": int(w.blowup_count.numpy()[0]), "nonfinite_actions": int(w.bad_action_count.numpy()[0]),
                "spawn_clamped": int(w.spawn_clamped.numpy()[0])}


def make_env(cfg: WarpCrowdConfig, render_depth: bool = True, cpu_workers: int = 1) -> VecEnv:
    """The task's environment: one ``WarpCrowdEnv``, or with ``cpu_workers != 1`` the worlds split over that
    many CPU processes (``ShardedEnv``, which checks the count and the device)."""
    if cpu_workers != 1:
        from warpcrowd.sharded import ShardedEnv

        return ShardedEnv(cfg, cpu_workers, render_depth=render_depth)
    return WarpCrowdEnv(cfg, render_depth=render_depth)


