"""The crowd's fundamental diagram (CPU): mean walking speed against density in a straight corridor
compared with Weidmann's (1993) relation for pedestrian flows.

Reference: Weidmann, U. (1993), "Transporttechnik der Fussgaenger - Transporttechnische Eigenschaften des
Fussgaengerverkehrs (Literaturauswertung)", Schriftenreihe des IVT Nr. 90, ETH Zurich:
    v(rho) = 1.34 m/s * (1 - exp(-1.913 p/m^2 * (1/rho - 1/5.4 p/m^2)))
i.e. 1.298 m/s at 0.5 p/m^2, 1.058 m/s at 1.0 p/m^2 and 0.762 m/s at 1.6 p/m^2.

Set-up (tests/physics_fixtures.measure_fundamental_diagram): a 4 m x 12 m corridor, walkers only, two
opposing streams in lanes (right-hand traffic) that turn round at the ends, the robot parked outside.
One world per density in one model (one compile). Measured in the middle 6 m after a 3 s warm-up over
5 s of simulated time; the reference is taken at the density measured there (and, as a second check, at
the nominal density). The walkers start in their lanes (those on the right of the axis walk one way, the
others the other way), as an ordered bidirectional flow; from a random start the lanes form within a few
seconds (benchmarks/fundamental_diagram.py --unordered).
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.config.enable_backward = False
wp.config.log_level = wp.LOG_WARNING

import physics_fixtures as F  # noqa: E402

WEIDMANN_1993 = {0.5: 1.298, 1.0: 1.058, 1.6: 0.762}     # m/s, from the formula above
TOLERANCE = 0.20


def test_weidmann_reference_values():
    for rho, v in WEIDMANN_1993.items():
        assert abs(float(F.weidmann_speed_mps(rho)) - v) < 1e-3


def test_mean_walking_speed_follows_weidmann_fundamental_diagram():
    res = F.measure_fundamental_diagram(sorted(WEIDMANN_1993), warmup_s=3.0, measure_s=5.0)
    assert res["blowups"] == 0
    lines = []
    for rho, local, v, ref in zip(res["nominal_ppm2"], res["local_ppm2"], res["speed_mps"], res["weidmann_mps"]):
        lines.append(f"rho {rho:.2f} (measured {local:.2f}) p/m^2: v {v:.3f} m/s, Weidmann {ref:.3f} "
                     f"(at nominal {WEIDMANN_1993[float(rho)]:.3f})")
    msg = "\n".join(lines)
    # the window really holds the densities we mean to test
    assert np.all(np.abs(res["local_ppm2"] - res["nominal_ppm2"]) < 0.3 * res["nominal_ppm2"]), msg
    assert np.all(np.abs(res["speed_mps"] - res["weidmann_mps"]) < TOLERANCE * res["weidmann_mps"]), msg
    nominal_ref = np.array([WEIDMANN_1993[float(r)] for r in res["nominal_ppm2"]])
    assert np.all(np.abs(res["speed_mps"] - nominal_ref) < TOLERANCE * nominal_ref), msg
    # and it falls with density
    assert np.all(np.diff(res["speed_mps"]) < 0), msg
    print(msg)


def test_walkers_keep_to_the_side_that_crowd_traffic_side_names():
    """Right-hand traffic (the default): in every world walkers heading +x walk at y < 0 and those heading -x at
    y > 0, from the reset on and after 4 s of walking; with ``crowd.traffic_side="left"`` the same crowd mirrored
    (y > 0 for +x); with ``"random"`` each world keeps to the side it drew (``World.world_lane_side``), both
    sides among six worlds. The side is drawn from a stream of its own: the crowd's placement, speeds and the
    densities are the same bit for bit whatever the side (so "right" reproduces the tables made before)."""
    lay = F.corridor_layout(4.0, 12.0)
    n_worlds = 6
    spawn = {}
    for side in ("right", "left", "random"):
        cfg = F.make_config(n_worlds, crowd=dict(max_pedestrians=24, density_ppm2=0.5, standing_fraction=0.0,
                                                 robot_repulsion_strength_N=0.0, traffic_side=side), seed=3)
        ep = F.straight_episodes(1, start_xy=(0.0, 8.0), goal_xy=(1.0, 8.0))    # the robot outside the corridor
        world = F.make_world(cfg, [lay], ep, forced_layouts=[0] * n_worlds)
        world.reset_all()
        lane = world.world_lane_side.numpy()
        expected = {"right": np.ones(n_worlds), "left": -np.ones(n_worlds)}.get(side)
        if expected is not None:
            np.testing.assert_array_equal(lane, expected)
        else:
            assert set(lane.tolist()) == {-1.0, 1.0}, lane
        act = F.actions_for_speed(world, 0.0)
        pf, active = world.ped_first_body.numpy(), world.ped_active.numpy().astype(bool)
        for phase in ("reset", "walked"):
            if phase == "walked":
                for _ in range(40):
                    world.step(act)
            q, qd = F.body_arrays(world)
            if phase == "reset":
                spawn[side] = (active, q[pf[active], :2], world.ped_desired_speed.numpy()[active],
                               world.world_density.numpy())
            for w in range(n_worlds):
                b = pf[w][active[w]]
                inside = np.abs(q[b, 0]) < 4.0                          # away from the turning zones at the ends
                if phase == "reset":
                    heading = np.where(world.ped_direction.numpy()[w][active[w]] > 0, 1.0, -1.0)[inside]
                else:
                    heading = np.sign(qd[b, 0])[inside]
                y = q[b, 1][inside]
                # the right of a walker heading +x is -y: keeping right (lane +1) puts +x walkers at y < 0
                plus_x, minus_x = lane[w] * y[heading > 0].mean(), lane[w] * y[heading < 0].mean()
                assert plus_x < -0.3 and minus_x > 0.3, (side, phase, w, lane[w], plus_x, minus_x)
    for side in ("left", "random"):
        for a, b in zip(spawn["right"], spawn[side]):
            np.testing.assert_array_equal(a, b)


def test_traffic_side_is_checked():
    import pytest

    from warpcrowd.config import ConfigError, CrowdConfig

    with pytest.raises(ConfigError, match="crowd.traffic_side='centre' is unknown; allowed 'right', 'left', 'random'"):
        CrowdConfig(traffic_side="centre").validate()
    assert [CrowdConfig(traffic_side=s).left_traffic_prob for s in ("right", "left", "random")] == [0.0, 1.0, 0.5]


def test_a_mixed_crowd_draws_each_episodes_inattentive_share_from_a_stream_of_its_own():
    """``crowd.inattentive_fraction_range`` (low, high): each world's share (``World.world_inattentive_fraction``)
    is drawn uniformly in that range, differs between worlds, and sets how many of its walkers ignore the robot;
    everything else of the crowd (who stands, where everyone starts, their speeds, the density) is the same bit
    for bit as with a fixed share, and no range leaves every episode at ``inattentive_fraction``."""
    from kernels.crowd import FLAG_INATTENTIVE, FLAG_STANDING

    lay = F.corridor_layout(4.0, 12.0)
    n_worlds = 8
    out = {}
    for name, crowd in (("fixed", dict(inattentive_fraction=0.3)),
                        ("mixed", dict(inattentive_fraction_range=(0.0, 1.0)))):
        cfg = F.make_config(n_worlds, crowd=dict(max_pedestrians=40, density_ppm2=1.0, **crowd), seed=5)
        ep = F.straight_episodes(1, start_xy=(0.0, 8.0), goal_xy=(1.0, 8.0))
        world = F.make_world(cfg, [lay], ep, forced_layouts=[0] * n_worlds)
        world.reset_all()
        active = world.ped_active.numpy().astype(bool)
        q, _ = F.body_arrays(world)
        flags = world.ped_flags.numpy()
        out[name] = dict(active=active, xy=q[world.ped_first_body.numpy()[active], :2],
                         speed=world.ped_desired_speed.numpy()[active], density=world.world_density.numpy(),
                         standing=(flags & FLAG_STANDING)[active], share=world.world_inattentive_fraction.numpy(),
                         inattentive=[(flags[w][active[w]] & FLAG_INATTENTIVE != 0).mean() for w in range(n_worlds)])
    fixed, mixed = out["fixed"], out["mixed"]
    np.testing.assert_allclose(fixed["share"], 0.3, atol=1e-7)
    assert np.all((mixed["share"] >= 0.0) & (mixed["share"] <= 1.0)) and np.ptp(mixed["share"]) > 0.4, mixed["share"]
    for k in ("active", "xy", "speed", "density", "standing"):
        np.testing.assert_array_equal(fixed[k], mixed[k], err_msg=k)
    # 16+ walkers a world: the share of them who ignore the robot follows the drawn chance
    assert np.corrcoef(mixed["share"], mixed["inattentive"])[0, 1] > 0.8, (mixed["share"], mixed["inattentive"])


def test_inattentive_fraction_range_is_checked():
    import pytest

    from warpcrowd.config import ConfigError, CrowdConfig

    with pytest.raises(ConfigError, match=r"crowd.inattentive_fraction_range\[1\]"):
        CrowdConfig(inattentive_fraction_range=(0.5, 0.2)).validate()
    with pytest.raises(ConfigError, match=r"crowd.inattentive_fraction_range\[0\]"):
        CrowdConfig(inattentive_fraction_range=(-0.1, 0.2)).validate()
    with pytest.raises(ConfigError, match="must be \\(low, high\\)"):
        CrowdConfig(inattentive_fraction_range=0.3).validate()
    assert CrowdConfig(inattentive_fraction_range=(0.1, 0.4)).inattentive_bounds == (0.1, 0.4)
    assert CrowdConfig(inattentive_fraction=0.25).inattentive_bounds == (0.25, 0.25)
