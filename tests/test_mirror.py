"""The mirrored policy (warpcrowd.mirror) against the mirror image of a rollout (CPU).

Two worlds in one symmetric corridor: world 1 is world 0 reflected in the corridor's axis (robot and standing
people at y -> -y, yaw -> -yaw). The shipped weights drive world 0 and their mirror image world 1; if the maps
of every observation group and of the actions are right, and the cameras are symmetric, the two robots trace
mirrored paths. The unmirrored weights in world 1 are the contrast: they do not."""

from __future__ import annotations

import os
from types import SimpleNamespace

import pytest
import torch
import warp as wp

wp.config.log_level = wp.LOG_WARNING

import physics_fixtures as F  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from warpcrowd.config import CameraConfig, CrowdConfig, SceneConfig, WarpCrowdConfig  # noqa: E402
from warpcrowd.mirror import mirror_actions, mirror_observations, mirrored  # noqa: E402
from warpcrowd.task import FAR_PERSON_M  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(ROOT, "checkpoints", "h200_5m_paper", "model_49.pt")
STEPS = 8
PEOPLE = [((-1.9, 0.9), 0.5), ((-0.3, -0.5), 2.0), ((-0.9, 1.3), -1.0)]     # (x, y), yaw of standing people


def _mirror_env(monkeypatch):
    from warpcrowd import task
    from warpcrowd.task import WarpCrowdEnv

    # the path on the corridor's axis (the planner's starts are jittered sideways: not their own mirror image)
    monkeypatch.setattr(task, "build_episode_table",
                        lambda layouts, **kw: F.straight_episodes(len(layouts), start_xy=(-3.0, 0.0), goal_xy=(4.0, 0.0)))

    cfg = WarpCrowdConfig(num_envs=2, device="cpu", seed=0, scene=SceneConfig(max_boxes=4),
                          crowd=CrowdConfig(max_pedestrians=4, density_ppm2=0.0),
                          camera=CameraConfig(noise_std_m_per_m2=0.0, dropout_prob=0.0))
    env = WarpCrowdEnv(cfg, layouts=[F.corridor_layout(3.0, 14.0)])
    w = env.world
    for k, sign in enumerate((1.0, -1.0)):
        F.place_robot(w, k, (-3.0, 0.25 * sign), yaw=0.3 * sign)
        for p, ((x, y), yaw) in enumerate(PEOPLE):
            F.place_pedestrian(w, k, p, (x, y * sign), yaw=yaw * sign)
    stop = torch.tensor([[-1.0, 0.0, 0.0]] * 2)                     # stand still: its own mirror image
    obs = None
    for _ in range(cfg.camera.history + 1):                       # the depth history: frames of this scene
        obs, _, _, _ = env.step(stop)
    return env, obs


def _rollout(env, obs, policy_0, policy_1, steps):
    poses = []
    for _ in range(steps):
        a = torch.cat([policy_0(obs)[:1], policy_1(obs)[1:]])
        obs, _, dones, _ = env.step(a)
        assert not bool(dones.any()), "an episode ended mid-test"
        poses.append(env.robot_pose()[0].clone())
    return torch.stack(poses)                                     # (T, 2, 3): x, y, yaw


@pytest.mark.skipif(not os.path.isfile(SHIPPED), reason="the shipped checkpoint is not in this checkout")
def test_the_mirrored_policy_drives_the_mirror_image_of_the_rollout(monkeypatch):
    """8 control steps (0.8 s, two depth histories' worth of new frames). Over longer horizons a pixel on a
    person's silhouette flips between hit and miss on a 1e-7 m difference (rounding, first at step 9 here), and
    the two rollouts part as any two chaotic ones do; up to then they agree to float rounding."""
    from warpcrowd.evaluation import load_policy

    env, obs = _mirror_env(monkeypatch)
    q = env.robot_pose()[0]
    flip = torch.tensor([1.0, -1.0, -1.0])
    assert torch.allclose(q[1], q[0] * flip, atol=1e-4), q
    m = mirror_observations(obs)                                  # world 1 sees what world 0 sees, mirrored
    for k in obs.keys():
        assert torch.allclose(m[k][0], obs[k][1], atol=1e-4), (k, float((m[k][0] - obs[k][1]).abs().max()))
    pi = load_policy(SHIPPED, env)
    poses = _rollout(env, obs, pi, mirrored(pi), steps=STEPS)
    moved = float(torch.linalg.norm(poses[-1, 0, :2] - q[0, :2]))
    err = float((poses[:, 1] - poses[:, 0] * flip).abs().max())
    print(f"mirrored: max |error| of x, y [m], yaw [rad] {err:.2e}; moved {moved:.2f} m")
    assert moved > 0.1, moved                                     # it drove, among the people
    assert err < 1e-4, err

    env, obs = _mirror_env(monkeypatch)                           # the contrast: the same weights unmirrored
    poses = _rollout(env, obs, pi, pi, steps=STEPS)
    err = float((poses[:, 1] - poses[:, 0] * flip).abs().max())
    print(f"unmirrored: max |error| {err:.2e}")
    assert err > 1e-2, err


def test_the_maps_are_involutions_and_match_the_layout():
    """Mirroring twice gives the observation back, every documented component gets its sign, and a group the
    module does not know is refused."""
    g = torch.Generator().manual_seed(0)
    obs = TensorDict({
        "depth": torch.rand(2, 3, 4, 5, generator=g), "state": torch.randn(2, 9, generator=g),
        "waypoints": torch.randn(2, 8, generator=g), "contact": torch.randn(2, 6, generator=g),
        "privileged": torch.randn(2, 34, generator=g), "aux_targets": torch.rand(2, 3, generator=g),
    }, batch_size=[2])
    m = mirror_observations(obs)
    twice = mirror_observations(m)
    for k in obs.keys():
        assert torch.equal(twice[k], obs[k]), k
    assert torch.equal(m["depth"][..., 0], obs["depth"][..., -1])
    assert torch.equal(m["state"][:, [1, 2, 4, 5, 8]], -obs["state"][:, [1, 2, 4, 5, 8]])
    assert torch.equal(m["state"][:, [0, 3, 6, 7]], obs["state"][:, [0, 3, 6, 7]])
    assert torch.equal(m["waypoints"][:, 1::2], -obs["waypoints"][:, 1::2])
    assert torch.equal(m["contact"][:, 2], -obs["contact"][:, 2])
    assert torch.equal(m["privileged"][:, 1:32:4], -obs["privileged"][:, 1:32:4])
    assert torch.equal(m["privileged"][:, 3:32:4], -obs["privileged"][:, 3:32:4])
    assert torch.equal(m["privileged"][:, 32:], obs["privileged"][:, 32:])
    empty = obs["privileged"].clone()
    empty[:, 28:30] = FAR_PERSON_M                                  # the 8th slot: no one
    assert torch.equal(mirror_observations(TensorDict({"privileged": empty}, batch_size=[2]))["privileged"][:, 28:32],
                       empty[:, 28:32])
    assert torch.equal(m["aux_targets"][:, [1, 0, 2]], obs["aux_targets"])
    a = torch.tensor([[0.5, 0.25, -0.75]])
    assert torch.equal(mirror_actions(a), torch.tensor([[0.5, -0.25, 0.75]]))
    with pytest.raises(ValueError, match="'extra'"):
        mirror_observations(TensorDict({"extra": torch.zeros(2, 1)}, batch_size=[2]))
    with pytest.raises(ValueError, match="width 8; expected 9"):
        mirror_observations(TensorDict({"state": torch.zeros(2, 8)}, batch_size=[2]))


def _asymmetry(actor, obs) -> float:
    """Mean squared gap between the actor's action means on mirrored observations and its mirrored means."""
    with torch.no_grad():
        a = actor(obs, stochastic_output=False)
        b = actor(mirror_observations(obs), stochastic_output=False)
    return float((b - mirror_actions(a)).pow(2).mean())


def test_the_mirror_loss_trains_the_actor_towards_its_own_mirror_image(tmp_path):
    """rsl-rl's Symmetry extension with warpcrowd.mirror.augment: from the same initial weights and the same
    rollouts' seed, 3 PPO iterations with ``train.mirror_loss_coef=10`` (and the augmented mini-batches) leave the
    actor far closer to its own mirror image than 3 without (measured: 2.5e-3 against 4.8e-2)."""
    from warpcrowd.checkpoint import WarpCrowdRunner
    from warpcrowd.policy import make_runner_cfg
    from warpcrowd.task import WarpCrowdEnv

    result = {}
    for coef in (0.0, 10.0):
        torch.manual_seed(0)
        cfg = WarpCrowdConfig(num_envs=4, device="cpu", seed=0, scene=SceneConfig(num_layouts=3),
                              crowd=CrowdConfig(max_pedestrians=4, density_ppm2=0.3))
        cfg.train.num_steps_per_env = 8
        cfg.train.mirror_augmentation = coef > 0.0
        cfg.train.mirror_loss_coef = coef
        env = WarpCrowdEnv(cfg)
        runner = WarpCrowdRunner(env, make_runner_cfg(cfg.train), log_dir=str(tmp_path / f"c{coef}"), device="cpu")
        obs = env.get_observations().clone()
        actor = runner.alg.actor
        before = _asymmetry(actor, obs)
        runner.learn(3)
        result[coef] = (before, _asymmetry(actor, obs), runner.alg.symmetry)
    (b0, a0, sym0), (b1, a1, sym1) = result[0.0], result[10.0]
    print(f"asymmetry before / after: no mirror loss {b0:.2e} / {a0:.2e}; mirror loss 10 {b1:.2e} / {a1:.2e}")
    assert b0 == pytest.approx(b1, rel=1e-5)                      # the same initial actor
    assert sym0 is None and sym1 is not None and sym1.use_data_augmentation and sym1.use_mirror_loss
    assert a1 < 0.2 * a0 and a1 < 0.2 * b1, (a0, a1, b1)


@pytest.mark.skipif(not os.path.isfile(SHIPPED), reason="the shipped checkpoint is not in this checkout")
def test_the_mirrored_export_is_the_mirrored_policy(tmp_path):
    """``train/export.py --mirror``: the TorchScript and ONNX files of MirroredActor give the mirrored policy's
    actions (and not the unmirrored ones), say so in their input layout, and load in the evaluation as is; so do
    the committed ones in checkpoints/h200_5m_paper/left_traffic and checkpoints/h200_5m_look_tied/left_traffic."""
    import json

    import numpy as np

    from warpcrowd.evaluation import load_policy
    from warpcrowd.mirror import MirroredActor
    from warpcrowd.policy import export_policy, onnx_actions
    from warpcrowd.task import WarpCrowdEnv

    env = WarpCrowdEnv(WarpCrowdConfig(num_envs=2, device="cpu", seed=1, scene=SceneConfig(num_layouts=2),
                                       crowd=CrowdConfig(max_pedestrians=8, density_ppm2=1.0)))
    for _ in range(3):
        obs, _, _, _ = env.step(torch.tensor([[0.5, 0.1, -0.2], [0.0, -0.3, 0.4]]))
    pi = load_policy(SHIPPED, env)
    paths = export_policy(MirroredActor(pi.actor, obs), tmp_path / "left")
    assert json.load(open(paths["io"]))["mirrored"] is True
    want, plain = mirrored(pi)(obs), pi(obs)
    assert float((want - plain).abs().max()) > 1e-2                # the mirror changes what the robot does
    np.testing.assert_allclose(onnx_actions(paths["onnx"], obs), want.numpy(), atol=1e-4, rtol=0)
    np.testing.assert_allclose(load_policy(paths["jit"], env)(obs).numpy(), want.numpy(), atol=1e-5, rtol=0)
    shipped = os.path.join(os.path.dirname(SHIPPED), "left_traffic")             # the committed export of it
    np.testing.assert_allclose(onnx_actions(os.path.join(shipped, "policy.onnx"), obs), want.numpy(), atol=1e-4, rtol=0)
    np.testing.assert_allclose(load_policy(os.path.join(shipped, "policy.pt"), env)(obs).numpy(), want.numpy(),
                               atol=1e-5, rtol=0)
    # the camera-tied policy's committed mirror image: mirrored, and its layout records the tie it needs
    tied = os.path.join(ROOT, "checkpoints", "h200_5m_look_tied")
    want_tied = mirrored(load_policy(os.path.join(tied, "model_50.pt"), env))(obs)
    io_tied = json.load(open(os.path.join(tied, "left_traffic", "policy_io.json")))
    assert io_tied["mirrored"] is True and io_tied["warpcrowd_cfg"]["robot"]["heading_follows_motion"] is True
    np.testing.assert_allclose(onnx_actions(os.path.join(tied, "left_traffic", "policy.onnx"), obs), want_tied.numpy(),
                               atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="'privileged' has no sign-flip mirror image"):
        MirroredActor(SimpleNamespace(obs_groups=["privileged"], obs_dim=34), obs)
