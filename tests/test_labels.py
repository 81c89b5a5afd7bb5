"""Auxiliary labels (wall left / right, nearest human in view) against hand-computed distances (CPU)."""

from __future__ import annotations

import math

import numpy as np
import warp as wp

wp.config.enable_backward = False
wp.config.log_level = wp.LOG_WARNING

from kernels import labels as kl  # noqa: E402
from warpcrowd.config import CameraConfig, TaskConfig  # noqa: E402
from warpcrowd.sensors import AuxLabels  # noqa: E402

DEV = "cpu"
R_ROBOT = 0.30
R_PED = 0.17
CAM = CameraConfig()
TASK = TaskConfig()


def make_inputs():
    """World 0: corridor along x (walls y = +2.0 and y = -1.5), robot at (0, 0.2) heading 30 deg.
    World 1: robot at the origin heading 90 deg (left = -x, right = +x); a pillar rotated 45 deg on the right,
    a low bench (top 0.2 m, below the 0.3 m ray) and an inactive slot on the left."""
    B, P = 4, 6
    pose = np.zeros((2, B, 3), np.float32)
    half = np.zeros((2, B, 3), np.float32)
    pose[0, 0], half[0, 0] = (0.0, 2.1, 0.0), (20.0, 0.1, 1.0)
    pose[0, 1], half[0, 1] = (0.0, -1.6, 0.0), (20.0, 0.1, 1.0)
    pose[1, 0], half[1, 0] = (3.0, 0.0, math.radians(45.0)), (0.5, 0.5, 1.0)
    pose[1, 1], half[1, 1] = (-1.0, 0.0, 0.0), (0.3, 0.8, 0.1)          # bench: z in [0, 0.2]
    pose[1, 2], half[1, 2] = (-2.0, 0.0, 0.0), (0.0, 5.0, 1.0)          # inactive (hx <= 0)
    robot = np.array([[0.0, 0.2, math.radians(30.0)], [0.0, 0.0, math.radians(90.0)]], np.float32)

    yaw0 = robot[0, 2]
    cam0 = robot[0, :2] + CAM.mount_forward_m * np.array([math.cos(yaw0), math.sin(yaw0)])
    ped = np.zeros((2, P, 2), np.float32)
    active = np.zeros((2, P), np.int32)

    def at(bearing_deg, dist):
        a = yaw0 + math.radians(bearing_deg)
        return cam0 + dist * np.array([math.cos(a), math.sin(a)])

    ped[0, 0], active[0, 0] = at(20.0, 3.0), 1        # in view: 3.0 - 0.17 = 2.83
    ped[0, 1], active[0, 1] = at(50.0, 1.0), 1        # outside the 87 deg FOV
    ped[0, 2], active[0, 2] = at(180.0, 0.8), 1       # behind
    ped[0, 3], active[0, 3] = at(-10.0, 1.5), 0       # in view but parked / inactive
    ped[0, 4], active[0, 4] = at(0.0, 11.0), 1        # beyond max range
    ped[0, 5], active[0, 5] = at(-40.0, 4.0), 1       # in view (edge), farther: 3.83
    ped[1, 0], active[1, 0] = (5.0, 5.0), 1           # world 1: heading +y from (0, 0.3); (5, 5) is 45 deg off
    ped[1, 1], active[1, 1] = (0.0, -3.0), 1          # behind
    return robot, pose, half, ped, active


def expected():
    c = math.cos(math.radians(30.0))
    left0 = (2.0 - 0.2) / c - R_ROBOT               # left = (-s, c): reaches y = 2.0
    right0 = (0.2 + 1.5) / c - R_ROBOT              # right = (s, -c): reaches y = -1.5
    right1 = 3.0 - 0.5 * math.sqrt(2.0) - R_ROBOT   # pillar corner on the +x axis
    return np.array([[left0, right0, 3.0 - R_PED],
                     [TASK.wall_label_cap_m, right1, TASK.human_label_cap_m]], np.float64)


def test_aux_labels_hand_computed():
    robot, pose, half, ped, active = make_inputs()
    lab = AuxLabels(2, CAM, TASK, R_PED, DEV)
    out = lab.compute(wp.array(robot, dtype=wp.vec3, device=DEV), wp.array(pose, dtype=wp.vec3, device=DEV),
                      wp.array(half, dtype=wp.vec3, device=DEV), wp.array(ped, dtype=wp.vec2, device=DEV),
                      wp.array(active, dtype=wp.int32, device=DEV)).numpy()
    want = expected()
    np.testing.assert_allclose(out, want, atol=1e-4)
    caps = np.array([TASK.wall_label_cap_m, TASK.wall_label_cap_m, TASK.human_label_cap_m])
    np.testing.assert_allclose(lab.labels_norm.numpy(), want / caps, atol=1e-5)
    assert lab.labels_torch.shape == (2, kl.NUM_LABELS)
    assert float(lab.labels_norm_torch.max()) <= 1.0


def test_wall_cap_and_robot_inside_box():
    # a wall 9 m away is capped at wall_label_cap_m; a robot whose centre is inside a box gets 0
    robot = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], np.float32)
    pose = np.array([[[0.0, 9.0, 0.0]], [[0.0, 0.1, 0.0]]], np.float32)
    half = np.array([[[5.0, 0.1, 1.0]], [[1.0, 0.5, 1.0]]], np.float32)
    ped = np.zeros((2, 1, 2), np.float32)
    active = np.zeros((2, 1), np.int32)
    lab = AuxLabels(2, CAM, TASK, R_PED, DEV)
    out = lab.compute(*(wp.array(a, dtype=t, device=DEV) for a, t in
                        ((robot, wp.vec3), (pose, wp.vec3), (half, wp.vec3), (ped, wp.vec2), (active, wp.int32))))
    out = out.numpy()
    np.testing.assert_allclose(out[0], [TASK.wall_label_cap_m, TASK.wall_label_cap_m, TASK.human_label_cap_m])
    np.testing.assert_allclose(out[1, :2], [0.0, 0.0])


def test_robot_pose_from_body_q():
    yaw = math.radians(-135.0)
    q = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    body_q = wp.array([wp.transform((9.0, 9.0, 9.0), wp.quat_identity()),
                       wp.transform((1.5, -2.0, 0.25), q)], dtype=wp.transform, device=DEV)

    class S:
        pass

    st = S()
    st.body_q = body_q
    lab = AuxLabels(1, CAM, TASK, R_PED, DEV)
    pose = lab.robot_pose_from_state(st, wp.array([1], dtype=wp.int32, device=DEV)).numpy()[0]
    np.testing.assert_allclose(pose, [1.5, -2.0, yaw], atol=1e-5)
