"""Small geometric Warp functions shared by the crowd, contact and label kernels (units: m, rad)."""

import warp as wp


@wp.func
def wrap_angle(a: float):
    """Wrap an angle to [-pi, pi)."""
    return a - 2.0 * wp.pi * wp.floor((a + wp.pi) / (2.0 * wp.pi))


@wp.func
def yaw_of(q: wp.quat):
    """Yaw (rotation about +z) of a quaternion (x, y, z, w)."""
    return wp.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))


@wp.func
def segment_param_2d(p: wp.vec2, a: wp.vec2, b: wp.vec2):
    """Parameter t in [0, 1] of the point a + t (b - a) of segment ab nearest to p (0 for a degenerate one)."""
    d = b - a
    L2 = wp.dot(d, d)
    t = float(0.0)
    if L2 > 1.0e-12:
        t = wp.clamp(wp.dot(p - a, d) / L2, 0.0, 1.0)
    return t


@wp.func
def closest_point_obb_2d(p: wp.vec2, c: wp.vec2, yaw: float, hx: float, hy: float):
    """Closest point to ``p`` on (or in) the rectangle centred at ``c`` with half extents (hx, hy), rotated by yaw."""
    cs = wp.cos(yaw)
    sn = wp.sin(yaw)
    d = p - c
    lx = cs * d[0] + sn * d[1]
    ly = -sn * d[0] + cs * d[1]
    qx = wp.clamp(lx, -hx, hx)
    qy = wp.clamp(ly, -hy, hy)
    return c + wp.vec2(cs * qx - sn * qy, sn * qx + cs * qy)


@wp.func
def signed_distance_obb_2d(p: wp.vec2, c: wp.vec2, yaw: float, hx: float, hy: float):
    """Signed distance from ``p`` to an oriented rectangle (negative inside)."""
    cs = wp.cos(yaw)
    sn = wp.sin(yaw)
    d = p - c
    lx = wp.abs(cs * d[0] + sn * d[1]) - hx
    ly = wp.abs(-sn * d[0] + cs * d[1]) - hy
    outside = wp.length(wp.vec2(wp.max(lx, 0.0), wp.max(ly, 0.0)))
    inside = wp.min(wp.max(lx, ly), 0.0)
    return outside + inside


@wp.func
def closest_points_segments(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3):
    """Parameters (s, t) of the closest points p1 + s (q1 - p1) and p2 + t (q2 - p2) of two segments.

    Ericson, *Real-Time Collision Detection* (2005), section 5.1.9.
    """
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    s = float(0.0)
    t = float(0.0)
    eps = 1.0e-9
    if a <= eps and e <= eps:
        return wp.vec2(0.0, 0.0)
    if a <= eps:
        t = wp.clamp(f / e, 0.0, 1.0)
    else:
        c = wp.dot(d1, r)
        if e <= eps:
            s = wp.clamp(-c / a, 0.0, 1.0)
        else:
            b = wp.dot(d1, d2)
            denom = a * e - b * b
            if denom > eps:
                s = wp.clamp((b * f - c * e) / denom, 0.0, 1.0)
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = wp.clamp(-c / a, 0.0, 1.0)
            elif t > 1.0:
                t = 1.0
                s = wp.clamp((b - c) / a, 0.0, 1.0)
    return wp.vec2(s, t)
