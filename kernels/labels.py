"""Auxiliary ground-truth targets from the simulator (the paper's aux outputs; trained, not used for control).

Per world, three distances [m] (and the same divided by their caps, in [0, 1]):

* ``[0]`` wall left: from the robot's surface (centre distance minus robot radius) to the nearest static box
  along the robot's +y body axis, a horizontal ray at ``ray_height_m`` (0.3 m) from the robot centre;
  capped at ``wall_cap_m``;
* ``[1]`` wall right: the same along -y;
* ``[2]`` human: from the camera to the surface of the nearest active pedestrian (centre distance minus
  radius, in the floor plane) whose centre lies inside the camera's horizontal field of view and within
  its maximum range; ``human_cap_m`` when none is in view.

Static boxes are given per world as ``box_pose[w, b] = (cx, cy, yaw)`` [m, m, rad] and
``box_half[w, b] = (hx, hy, hz)`` [m]; a box stands on the floor (its z span is [0, 2 hz]); a slot with
``hx <= 0`` is inactive. Stateless: arrays in, arrays out; nothing here imports the project.
"""

from __future__ import annotations

import warp as wp

LABEL_WALL_LEFT = 0
LABEL_WALL_RIGHT = 1
LABEL_HUMAN = 2
NUM_LABELS = 3

_MISS = 1.0e10


@wp.func
def ray_box_2d(origin: wp.vec2, direction: wp.vec2, center: wp.vec2, yaw: float, half: wp.vec2) -> float:
    """Entry distance of a floor-plane ray (unit ``direction``) into an oriented rectangle; 0 if the origin is
    inside; a large value (1e10) on a miss."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    r = origin - center
    o = wp.vec2(c * r[0] + s * r[1], -s * r[0] + c * r[1])          # rotate by -yaw into the box frame
    d = wp.vec2(c * direction[0] + s * direction[1], -s * direction[0] + c * direction[1])
    t_near = float(-_MISS)
    t_far = float(_MISS)
    hit = bool(True)
    for i in range(2):
        if wp.abs(d[i]) < 1.0e-9:
            if o[i] < -half[i] or o[i] > half[i]:
                hit = False
        else:
            inv = 1.0 / d[i]
            t0 = (-half[i] - o[i]) * inv
            t1 = (half[i] - o[i]) * inv
            t_near = wp.max(t_near, wp.min(t0, t1))
            t_far = wp.min(t_far, wp.max(t0, t1))
    if not hit or t_far < t_near or t_far < 0.0:
        return _MISS
    return wp.max(t_near, 0.0)


@wp.kernel(enable_backward=False)
def aux_labels_kernel(
    robot_pose: wp.array(dtype=wp.vec3),
    box_pose: wp.array2d(dtype=wp.vec3),
    box_half: wp.array2d(dtype=wp.vec3),
    ped_xy: wp.array2d(dtype=wp.vec2),
    ped_active: wp.array2d(dtype=wp.int32),
    robot_radius_m: float,
    ray_height_m: float,
    ped_radius_m: float,
    camera_forward_m: float,
    camera_hfov_rad: float,
    camera_max_range_m: float,
    wall_cap_m: float,
    human_cap_m: float,
    out_labels_m: wp.array2d(dtype=wp.float32),
    out_labels_norm: wp.array2d(dtype=wp.float32),
):
    """One thread per world. ``robot_pose[w] = (x, y, yaw)``; the camera sits ``camera_forward_m`` ahead of
    the robot centre on its +x axis and looks along it."""
    w = wp.tid()
    pose = robot_pose[w]
    p = wp.vec2(pose[0], pose[1])
    cy = wp.cos(pose[2])
    sy = wp.sin(pose[2])
    left = wp.vec2(-sy, cy)

    t_left = float(_MISS)
    t_right = float(_MISS)
    for b in range(box_pose.shape[1]):
        half = box_half[w, b]
        if half[0] > 0.0 and ray_height_m <= 2.0 * half[2]:
            bp = box_pose[w, b]
            center = wp.vec2(bp[0], bp[1])
            half2 = wp.vec2(half[0], half[1])
            t_left = wp.min(t_left, ray_box_2d(p, left, center, bp[2], half2))
            t_right = wp.min(t_right, ray_box_2d(p, -left, center, bp[2], half2))
    wall_left = wp.clamp(t_left - robot_radius_m, 0.0, wall_cap_m)
    wall_right = wp.clamp(t_right - robot_radius_m, 0.0, wall_cap_m)

    cam = p + camera_forward_m * wp.vec2(cy, sy)
    tan_half = wp.tan(0.5 * camera_hfov_rad)
    human = float(human_cap_m)
    for k in range(ped_xy.shape[1]):
        if ped_active[w, k] != 0:
            r = ped_xy[w, k] - cam
            lx = cy * r[0] + sy * r[1]               # along the optical axis
            ly = -sy * r[0] + cy * r[1]              # to the left
            dist = wp.length(r)
            if lx > 0.0 and wp.abs(ly) <= lx * tan_half and dist <= camera_max_range_m:
                human = wp.min(human, wp.max(dist - ped_radius_m, 0.0))

    out_labels_m[w, 0] = wall_left
    out_labels_m[w, 1] = wall_right
    out_labels_m[w, 2] = human
    out_labels_norm[w, 0] = wall_left / wall_cap_m
    out_labels_norm[w, 1] = wall_right / wall_cap_m
    out_labels_norm[w, 2] = human / human_cap_m
