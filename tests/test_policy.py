"""Tests of warpcrowd.policy and warpcrowd.checkpoint on CPU with a tiny synthetic VecEnv (fast, < 60 s).

The synthetic env produces the warpcrowd observation contract (depth history, state, waypoints, contact,
privileged, aux_targets) with structure the aux head can learn: each depth frame is a left half at the
"left wall" depth, a right half at the "right wall" depth and a central "human" block, and
``aux_targets`` are the mean depths of those three regions of the newest frame.

What is checked:
1. ``WarpCrowdRunner.learn(2)`` writes checkpoints; a new runner resumes from one at the saved iteration
   with weights and optimizer state restored, and keeps training from there.
2. The joint aux loss makes the aux MSE fall over 20 updates, much more than with ``aux_loss_coef=0``.
3. Rollout storage holds the observations the env produced at each step (not shifted by one), and the
   same check does catch the shift for an env that returns persistent, in-place updated buffers.
4. ONNX and TorchScript exports reproduce the torch inference policy within 1e-4; no aux head in them.
5. Bad checkpoints raise ``CheckpointError`` naming the file: missing, truncated, a pickle with a code
   payload (refused, payload not run), missing keys, wrong architecture (naming the parameter); a failed
   load or a failed save leaves the files on disk untouched.
"""

from __future__ import annotations

import hashlib
import os
import pickle

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from rsl_rl.env import VecEnv

from warpcrowd.checkpoint import (CheckpointError, WarpCrowdRunner, load_checkpoint,
                                  save_checkpoint_atomic)
from warpcrowd.config import TrainConfig, WarpCrowdConfig
from warpcrowd.policy import (AuxCNNModel, PPOAux, WarpCrowdCNNModel, actor_io, aux_parameters,
                              build_actor, export_policy, make_runner_cfg, onnx_actions,
                              split_actor_obs)


# ------------------------------------------------------------------------------------- synthetic env


class SyntheticNavEnv(VecEnv):
    """Auto-resetting synthetic env with the warpcrowd observation groups.

    ``inplace=True`` imitates a careless Warp binding: observations live in persistent buffers that are
    overwritten in place every step (rsl-rl then stores every observation one step late).
    """

    def __init__(self, num_envs=4, height=24, width=32, history=4, privileged_dim=36,
                 max_episode_length=12, seed=0, inplace=False, record=False, expert=False):
        self.num_envs, self.num_actions = num_envs, 3
        self.max_episode_length = max_episode_length
        self.device = "cpu"
        self.cfg = {"synthetic": True}
        self.h, self.w, self.k, self.p = height, width, history, privileged_dim
        self.inplace, self.record = inplace, record
        self.expert = expert        # an "expert_actions" group: the opposite of what the reward wants (-target)
        self.gen = torch.Generator().manual_seed(seed)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self.walls = self._rand(num_envs, 2) * 0.9 + 0.05          # left, right wall depth in [0.05, 0.95]
        self.target = self._rand(num_envs, 3) * 2 - 1              # what the reward wants the actions to be
        self.depth = torch.stack([self._frame()] * history, dim=1)  # (N, K, H, W), frame 0 newest
        self.produced: list[TensorDict] = []
        self._obs = self._make_obs()

    def _rand(self, *shape):
        return torch.rand(*shape, generator=self.gen)

    def _frame(self) -> torch.Tensor:
        n, h, w = self.num_envs, self.h, self.w
        frame = torch.empty(n, h, w)
        frame[:, :, : w // 2] = self.walls[:, :1, None]
        frame[:, :, w // 2:] = self.walls[:, 1:, None]
        human = self._rand(n, 1, 1) * 0.9 + 0.05
        frame[:, h // 4: 3 * h // 4, 3 * w // 8: 5 * w // 8] = human
        frame += 0.02 * torch.randn(n, h, w, generator=self.gen)
        return frame.clamp(0.0, 1.0)

    def _aux_targets(self, depth: torch.Tensor) -> torch.Tensor:
        f, h, w = depth[:, 0], self.h, self.w
        return torch.stack([f[:, :, : w // 2].mean((1, 2)), f[:, :, w // 2:].mean((1, 2)),
                            f[:, h // 4: 3 * h // 4, 3 * w // 8: 5 * w // 8].mean((1, 2))], dim=1)

    def _make_obs(self) -> TensorDict:
        n = self.num_envs
        state = torch.cat([self.target, self.walls, self._rand(n, 4)], dim=1)          # (N, 9)
        waypoints = torch.cat([self.target[:, :2].repeat(1, 5)], dim=1) + 0.01 * self._rand(n, 10)
        groups = {
            "depth": self.depth,
            "state": state,
            "waypoints": waypoints,
            "contact": self._rand(n, 6),
            "privileged": torch.cat([self.walls, self._rand(n, self.p - 2)], dim=1),
            "attention": (self._rand(n, 8) < 0.2).float(),
            "aux_targets": self._aux_targets(self.depth),
        }
        if self.expert:
            groups["expert_actions"] = -self.target.clone()
        if self.inplace:
            if not hasattr(self, "_buffers"):
                self._buffers = {k: v.clone() for k, v in groups.items()}
            for k, v in groups.items():
                self._buffers[k].copy_(v)
            groups = self._buffers
        td = TensorDict(groups, batch_size=[n])
        if self.record:
            self.produced.append(td.clone())
        return td

    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions):
        a = actions.clamp(-1, 1)
        rewards = 1.0 - (a - self.target).pow(2).sum(1)
        self.episode_length_buf += 1
        time_outs = self.episode_length_buf >= self.max_episode_length
        terminated = self._rand(self.num_envs) < 0.02
        dones = time_outs | terminated
        # walls drift within an episode, are redrawn on reset
        self.walls = (self.walls + 0.05 * torch.randn(self.num_envs, 2, generator=self.gen)).clamp(0.05, 0.95)
        if dones.any():
            idx = dones.nonzero().squeeze(-1)
            self.walls[idx] = self._rand(len(idx), 2) * 0.9 + 0.05
            self.target[idx] = self._rand(len(idx), 3) * 2 - 1
            self.episode_length_buf[idx] = 0
        self.depth = torch.cat([self._frame()[:, None], self.depth[:, :-1]], dim=1)  # a new tensor every step
        self._obs = self._make_obs()
        return self._obs, rewards, dones.long(), {"time_outs": time_outs,
                                                  "log": {"/synthetic/terminated": terminated.float().mean()}}


def small_cfg(**train_overrides) -> dict:
    kw = dict(num_steps_per_env=8, num_learning_epochs=2, num_mini_batches=2, save_interval=50)
    kw.update(train_overrides)
    return make_runner_cfg(TrainConfig(**kw))


def make_runner(env=None, log_dir=None, cfg=None, seed=0, warpcrowd_cfg=None) -> WarpCrowdRunner:
    torch.manual_seed(seed)
    env = env or SyntheticNavEnv()
    return WarpCrowdRunner(env, cfg or small_cfg(), log_dir=None if log_dir is None else str(log_dir),
                           warpcrowd_cfg=warpcrowd_cfg)


def file_digest(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


# ------------------------------------------------------------------------------------------ 0. config


def test_runner_cfg_shape_and_models():
    cfg = small_cfg(mixed_precision=True, aux_loss_coef=0.5)
    assert cfg["algorithm"]["class_name"] == "warpcrowd.policy:PPOAux"
    assert cfg["algorithm"]["use_mixed_precision"] is True and cfg["algorithm"]["aux_loss_coef"] == 0.5
    assert cfg["algorithm"]["share_cnn_encoders"] is False
    assert cfg["actor"]["class_name"] == "warpcrowd.policy:AuxCNNModel"
    assert cfg["actor"]["distribution_cfg"]["init_std"] == 0.5
    assert cfg["obs_groups"]["actor"] == ["depth", "state", "waypoints", "contact"]
    assert cfg["obs_groups"]["critic"][-1] == "privileged"
    runner = make_runner(env=SyntheticNavEnv(height=30, width=40, history=3, privileged_dim=20))
    actor, critic = runner.alg.actor, runner.alg.critic
    assert isinstance(actor, AuxCNNModel) and isinstance(critic, WarpCrowdCNNModel)
    assert isinstance(runner.alg, PPOAux)
    assert actor.obs_channels_2d == [3] and list(actor.obs_dims_2d[0]) == [30, 40]   # read from the obs
    assert actor.obs_dim == 9 + 10 + 6 and critic.obs_dim == 9 + 10 + 6 + 20
    # separate encoders: no parameter appears twice in the optimizer
    params = [p for g in runner.alg.optimizer.param_groups for p in g["params"]]
    assert len(params) == len({id(p) for p in params})
    assert {id(p) for p in aux_parameters(actor)} <= {id(p) for p in params}
    with pytest.raises(ValueError, match="label"):
        make_runner_cfg(TrainConfig(), obs_groups_actor=("depth", "aux_targets"))


def test_privileged_actor_reads_the_privileged_group():
    cfg = small_cfg(privileged_actor=True)
    assert cfg["obs_groups"]["actor"] == ["depth", "state", "waypoints", "contact", "privileged"]
    runner = make_runner(env=SyntheticNavEnv(height=30, width=40, history=3, privileged_dim=20), cfg=cfg)
    actor = runner.alg.actor
    assert actor.obs_dim == 9 + 10 + 6 + 20
    obs = runner.env.get_observations()
    other = obs.clone()
    other["privileged"] = other["privileged"] + 1.0
    with torch.no_grad():
        assert not torch.allclose(actor(obs), actor(other))   # the privileged input reaches the actions
    with pytest.raises(Exception, match="train.privileged_actor"):
        TrainConfig(privileged_actor="yes").validate()

def test_critic_sees_attention_adds_the_group_to_the_critic_only():
    """``train.critic_sees_attention``: the critic reads the ``attention`` group (its value moves with it), the
    actor does not (the same actions whatever it holds); off, neither reads it."""
    assert "attention" not in small_cfg()["obs_groups"]["critic"]
    cfg = small_cfg(critic_sees_attention=True)
    assert cfg["obs_groups"]["critic"] == ["depth", "state", "waypoints", "contact", "privileged", "attention"]
    assert cfg["obs_groups"]["actor"] == ["depth", "state", "waypoints", "contact"]
    runner = make_runner(env=SyntheticNavEnv(height=30, width=40, history=3, privileged_dim=20), cfg=cfg)
    actor, critic = runner.alg.actor, runner.alg.critic
    assert actor.obs_dim == 9 + 10 + 6 and critic.obs_dim == 9 + 10 + 6 + 20 + 8
    obs = runner.env.get_observations()
    other = obs.clone()
    other["attention"] = 1.0 - other["attention"]
    with torch.no_grad():
        assert not torch.allclose(critic(obs), critic(other))
        assert torch.equal(actor(obs), actor(other))
    runner.learn(1)
    with pytest.raises(Exception, match="train.critic_sees_attention"):
        TrainConfig(critic_sees_attention=1).validate()


def test_actor_sees_attention_adds_the_group_to_both_and_needs_the_privileged_actor():
    """``train.actor_sees_attention``: the privileged actor also reads who of the nearest people ignores the robot
    (its actions move with the flags), the critic too; without ``train.privileged_actor`` it is refused, naming both."""
    cfg = small_cfg(privileged_actor=True, actor_sees_attention=True)
    assert cfg["obs_groups"]["actor"] == ["depth", "state", "waypoints", "contact", "privileged", "attention"]
    assert cfg["obs_groups"]["critic"] == ["depth", "state", "waypoints", "contact", "privileged", "attention"]
    runner = make_runner(env=SyntheticNavEnv(height=30, width=40, history=3, privileged_dim=20), cfg=cfg)
    actor, critic = runner.alg.actor, runner.alg.critic
    assert actor.obs_dim == 9 + 10 + 6 + 20 + 8 and critic.obs_dim == actor.obs_dim
    obs = runner.env.get_observations()
    other = obs.clone()
    other["attention"] = 1.0 - other["attention"]
    with torch.no_grad():
        assert not torch.allclose(actor(obs), actor(other))
    runner.learn(1)
    with pytest.raises(Exception, match="train.actor_sees_attention=true needs train.privileged_actor=true"):
        TrainConfig(actor_sees_attention=True).validate()
    with pytest.raises(Exception, match="train.actor_sees_attention"):
        TrainConfig(privileged_actor=True, actor_sees_attention="true").validate()


def test_image_only_set_does_not_crash_normalizer():
    env = SyntheticNavEnv()
    cfg = small_cfg()
    cfg["obs_groups"]["critic"] = ["depth"]
    with pytest.warns(UserWarning, match="obs_normalization switched off"):
        runner = make_runner(env=env, cfg=cfg)
    runner.learn(1)  # rsl-rl 5.5.1's own CNNModel raises in update_normalization here


# --------------------------------------------------------------------------------- 1. learn + resume


def test_learn_checkpoint_and_resume(tmp_path):
    wc_cfg = WarpCrowdConfig(num_envs=4, device="cpu", seed=3)
    runner = make_runner(log_dir=tmp_path, warpcrowd_cfg=wc_cfg)
    runner.learn(2)
    ckpt = tmp_path / "model_1.pt"
    assert (tmp_path / "model_0.pt").is_file() and ckpt.is_file()
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]
    saved = load_checkpoint(ckpt)
    assert saved["iter"] == 1
    infos = saved["infos"]
    assert infos["obs_shapes"]["depth"]["shape"] == [4, 24, 32]
    assert infos["obs_groups"]["actor"] == ["depth", "state", "waypoints", "contact"]
    assert WarpCrowdConfig.from_dict(infos["warpcrowd_cfg"]) == wc_cfg

    runner2 = make_runner(seed=123)
    before = {k: v.clone() for k, v in runner2.alg.actor.state_dict().items()}
    runner2.load(str(ckpt))
    assert runner2.current_learning_iteration == 1
    for k, v in saved["actor_state_dict"].items():
        assert torch.equal(runner2.alg.actor.state_dict()[k], v), k
    assert any(not torch.equal(before[k], v) for k, v in saved["actor_state_dict"].items())
    opt_now, opt_saved = runner2.alg.optimizer.state_dict(), saved["optimizer_state_dict"]
    assert opt_now["state"].keys() == opt_saved["state"].keys() and len(opt_now["state"]) > 0
    for i, st in opt_saved["state"].items():
        for k, v in st.items():
            assert torch.equal(opt_now["state"][i][k], v), (i, k)
    step_saved = float(opt_saved["state"][0]["step"])
    assert step_saved == 2 * 2 * 2  # 2 iterations x 2 epochs x 2 mini-batches
    assert runner2.alg.learning_rate == opt_saved["param_groups"][0]["lr"]

    runner2.learn(1)  # continues at the saved iteration index (rsl-rl semantics) with Adam's moments
    assert runner2.current_learning_iteration == 1
    assert float(runner2.alg.optimizer.state_dict()["state"][0]["step"]) == step_saved + 4


def test_init_from_adds_a_rear_camera_without_changing_the_policy(tmp_path):
    """Warm start with an extra camera: the widened actor and critic compute exactly what the checkpoint's did
    on the front channels, whatever the rear camera sees; the optimizer and iteration start fresh."""
    from warpcrowd.config import CameraConfig

    old = make_runner(log_dir=tmp_path, warpcrowd_cfg=WarpCrowdConfig(num_envs=4, device="cpu"))
    old.learn(2)
    ckpt = str(tmp_path / "model_1.pt")
    rear_cfg = WarpCrowdConfig(num_envs=4, device="cpu", camera=CameraConfig(extra_cameras=["rear"]))
    env8 = SyntheticNavEnv(history=8, seed=5)                           # 4 frames x (front, rear)
    new = make_runner(env=env8, seed=9, warpcrowd_cfg=rear_cfg)
    new.init_from(ckpt)
    assert new.current_learning_iteration == 0 and len(new.alg.optimizer.state_dict()["state"]) == 0
    obs8 = env8.get_observations()
    obs4 = obs8.clone()
    obs4["depth"] = obs8["depth"][:, 0::2].clone()                      # channel k * 2 + 0: frame k, front
    torch.testing.assert_close(new.get_inference_policy()(obs8), old.get_inference_policy()(obs4))
    torch.testing.assert_close(new.alg.critic(obs8), old.alg.critic(obs4))
    w = new.alg.actor.state_dict()["cnns.depth.cnn.0.weight"]
    assert w.shape[1] == 8 and torch.count_nonzero(w[:, 1::2]) == 0 and torch.count_nonzero(w[:, 0::2]) > 0
    # and back: a checkpoint with a rear camera does not fit a front-only run
    new.save(str(tmp_path / "rear.pt"))
    with pytest.raises(CheckpointError, match="missing \\['rear'\\]"):
        make_runner(warpcrowd_cfg=WarpCrowdConfig(num_envs=4, device="cpu")).init_from(str(tmp_path / "rear.pt"))


def test_desired_kl_sets_how_far_one_iteration_moves_the_policy():
    """``train.desired_kl`` reaches rsl-rl's adaptive schedule: the learning rate is divided by 1.5 after each
    mini-batch whose KL from the rollout policy exceeds 2x the target and multiplied by 1.5 below half of it. One
    iteration of 2 epochs x 2 mini-batches: the first mini-batch has KL 0 (the policy has not moved: no change), the
    other three move the rate one way or the other depending only on the target."""
    lr0 = TrainConfig().learning_rate
    rates = {}
    for kl in (1e-9, 0.9):
        runner = make_runner(cfg=small_cfg(desired_kl=kl))
        assert runner.alg.desired_kl == kl
        runner.learn(1)
        rates[kl] = runner.alg.learning_rate
    assert rates[1e-9] == pytest.approx(lr0 / 1.5 ** 3)
    assert rates[0.9] == pytest.approx(lr0 * 1.5 ** 3)
    assert small_cfg()["algorithm"]["desired_kl"] == 0.01   # the default, as every committed run had
    for bad in (0.0, -0.01, 2.0, float("nan"), "0.01"):
        with pytest.raises(Exception, match="train.desired_kl"):
            TrainConfig(desired_kl=bad).validate()


def _imitation_run(coef: float, iterations: int = 12, decay: int = 0):
    """Train on the synthetic env whose expert commands the opposite of what the reward pays for; return the
    logged losses and the actor's final mean squared distance from the expert on fresh observations."""
    cfg = small_cfg(imitation_coef=coef, imitation_iterations=decay, num_learning_epochs=3, num_steps_per_env=12)
    env = SyntheticNavEnv(num_envs=8, seed=2, expert=True)
    runner = make_runner(env=env, cfg=cfg, seed=2)
    logged = []
    update = runner.alg.update

    def recording_update():
        d = update()
        logged.append(d)
        return d

    runner.alg.update = recording_update
    runner.learn(iterations)
    obs = SyntheticNavEnv(num_envs=64, seed=9, expert=True).get_observations()
    with torch.inference_mode():
        mean = runner.get_inference_policy()(obs)
    return logged, float((mean - obs["expert_actions"]).pow(2).mean())


def test_imitation_loss_pulls_the_actor_toward_the_expert_against_the_reward():
    """``train.imitation_coef``: the MSE to the expert's actions joins the PPO loss. The synthetic expert commands
    -target while the reward pays for +target, so PPO alone moves the actor away from the expert and only the
    imitation term can bring it closer."""
    logged, mse_on = _imitation_run(5.0)
    _, mse_off = _imitation_run(0.0)
    curve = [d["imitation"] for d in logged]
    print(f"imitation MSE first->last: {curve[0]:.3f}->{curve[-1]:.3f}; held-out MSE to the expert: coef=5 "
          f"{mse_on:.3f}, coef=0 {mse_off:.3f}")
    assert curve[-1] < 0.5 * curve[0]
    assert mse_on < 0.5 * mse_off
    assert all(d["imitation_weight"] == 5.0 for d in logged)      # imitation_iterations=0: constant


def test_imitation_weight_decays_linearly_and_resumes_where_it_was(tmp_path):
    logged, _ = _imitation_run(2.0, iterations=6, decay=4)
    assert [d["imitation_weight"] for d in logged] == pytest.approx([2.0, 1.5, 1.0, 0.5, 0.0, 0.0])
    cfg = small_cfg(imitation_coef=2.0, imitation_iterations=4)
    runner = make_runner(env=SyntheticNavEnv(expert=True), cfg=cfg, log_dir=tmp_path)
    runner.learn(2)                                      # iterations 0, 1; model_1.pt after the second
    runner.save(str(tmp_path / "model_1.pt"))
    resumed = make_runner(env=SyntheticNavEnv(expert=True), cfg=cfg)
    resumed.load(str(tmp_path / "model_1.pt"))
    assert resumed.alg.updates_done == 2 and resumed.alg.imitation_weight() == pytest.approx(1.0)


def test_imitation_needs_the_expert_group_and_keeps_it_out_of_the_actor():
    with pytest.raises(ValueError, match="expert_actions"):
        make_runner(cfg=small_cfg(imitation_coef=1.0))               # the env computes no expert_actions
    cfg = make_runner_cfg(TrainConfig(imitation_coef=1.0), obs_groups_actor=("depth", "state", "expert_actions"))
    with pytest.raises(ValueError, match="leak"):
        make_runner(env=SyntheticNavEnv(expert=True), cfg=cfg)
    for field, bad in (("imitation_coef", -1.0), ("imitation_iterations", 1.5), ("imitation_margin_m", 0.0)):
        with pytest.raises(Exception, match=f"train.{field}"):
            TrainConfig(**{field: bad}).validate()


def test_mixed_precision_update_runs():
    runner = make_runner(cfg=small_cfg(mixed_precision=True))
    runner.learn(1)
    assert runner.alg.use_mixed_precision


# ----------------------------------------------------------------------------------------- 2. aux loss


def test_ppoaux_update_is_the_upstream_update_plus_aux_lines():
    """Tripwire for rsl-rl upgrades: PPOAux.update is a copy of PPO.update with lines only added."""
    import difflib
    import inspect

    from rsl_rl.algorithms import PPO

    upstream = inspect.getsource(PPO.update).splitlines()
    ours = inspect.getsource(PPOAux.update).splitlines()
    diff = [ln for ln in difflib.ndiff(upstream, ours) if ln[:1] in "+-?"]
    assert not [ln for ln in diff if ln.startswith(("- ", "? "))], "PPO.update changed upstream; re-copy it"
    assert any("[aux]" in ln for ln in diff)


def _aux_curve(coef: float, iterations: int = 20) -> list[float]:
    cfg = small_cfg(aux_loss_coef=coef, num_learning_epochs=3, num_steps_per_env=12)
    runner = make_runner(env=SyntheticNavEnv(num_envs=8, seed=1), cfg=cfg, seed=1)
    curve = []
    update = runner.alg.update

    def recording_update():
        d = update()
        curve.append(d["aux"])
        return d

    runner.alg.update = recording_update
    runner.learn(iterations)
    return curve


def test_aux_loss_decreases_only_when_trained():
    on, off = _aux_curve(1.0), _aux_curve(0.0)
    ratio_on = np.mean(on[-3:]) / on[0]
    ratio_off = np.mean(off[-3:]) / off[0]
    print(f"aux MSE first->last3: coef=1 {on[0]:.4f}->{np.mean(on[-3:]):.4f} (x{ratio_on:.2f}); "
          f"coef=0 {off[0]:.4f}->{np.mean(off[-3:]):.4f} (x{ratio_off:.2f})")
    assert ratio_on < 0.6              # seed 1: ~0.36 (seeds 2, 3: 0.36, 0.47)
    assert ratio_on < 0.7 * ratio_off  # coef=0: ~0.9-1.3, the head gets no gradient


# ----------------------------------------------------------------------------- 3. storage not shifted


def _stored_vs_produced(env: SyntheticNavEnv):
    runner = make_runner(env=env)
    env.produced.clear()
    env.produced.append(env.get_observations().clone())  # what the runner's first act() sees
    runner.learn(1)
    stored = runner.alg.storage.observations  # (T, N); clear() only resets the write index
    return stored, env.produced


def test_storage_holds_unshifted_observations():
    stored, produced = _stored_vs_produced(SyntheticNavEnv(record=True))
    T = stored.batch_size[0]
    assert len(produced) == T + 1
    for t in range(T):
        for key in produced[t].keys():
            assert torch.equal(stored[t][key], produced[t][key]), (t, key)
    # the check is able to fail: in-place observation buffers shift every stored step by one
    stored_bad, produced_bad = _stored_vs_produced(SyntheticNavEnv(record=True, inplace=True))
    assert not torch.equal(stored_bad[0]["depth"], produced_bad[0]["depth"])
    for t in range(T):
        assert torch.equal(stored_bad[t]["depth"], produced_bad[t + 1]["depth"]), t


# ------------------------------------------------------------------------------------------- 4. export


def test_export_matches_torch_and_has_no_aux_head(tmp_path):
    env = SyntheticNavEnv(height=48, width=64)  # the default camera resolution
    runner = make_runner(env=env)
    runner.learn(1)  # non-trivial normalizer statistics
    paths = export_policy(runner, tmp_path / "export")
    assert sorted(os.listdir(tmp_path / "export")) == ["policy.onnx", "policy.pt", "policy_io.json"]

    policy = runner.get_inference_policy()
    obs = SyntheticNavEnv(height=48, width=64, seed=7).get_observations()
    with torch.inference_mode():
        ref = policy(obs).numpy()
    act_onnx = onnx_actions(paths["onnx"], obs)
    np.testing.assert_allclose(act_onnx, ref, atol=1e-4, rtol=0)

    jit = torch.jit.load(paths["jit"])
    obs_1d, obs_2d = split_actor_obs(actor_io(policy), obs)
    with torch.inference_mode():
        np.testing.assert_allclose(jit(obs_1d, obs_2d).numpy(), ref, atol=1e-5, rtol=0)

    # no aux head in the exports (and everything else is there)
    import onnx
    n_aux = sum(p.numel() for p in aux_parameters(policy))
    n_std = sum(p.numel() for p in policy.distribution.parameters())
    n_actor = sum(p.numel() for p in policy.parameters())
    jit_keys = list(jit.state_dict())
    assert not [k for k in jit_keys if "aux" in k]
    n_jit = sum(p.numel() for p in jit.parameters())
    assert n_jit == n_actor - n_aux - n_std
    model = onnx.load(paths["onnx"])
    assert not [i.name for i in model.graph.initializer if "aux" in i.name]
    onnx_weights = sum(int(np.prod(i.dims)) for i in model.graph.initializer if len(i.dims) >= 1)
    # the CNN/MLP weights plus the normalizer's mean and (std + eps) constants; the head would add n_aux
    assert 0 <= onnx_weights - n_jit <= 2 * policy.obs_dim + 8 < n_aux
    assert [i.name for i in model.graph.input] == ["obs", "depth"]


# ----------------------------------------------------------------------------------- 5. load errors


@pytest.fixture(scope="module")
def checkpoint_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("ckpt")
    runner = make_runner()
    path = d / "model_0.pt"
    runner.save(str(path))
    return path


class _Payload:
    """Unpickling this calls open(marker, "w"): it would create the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _dir_state(d):
    return {p: file_digest(os.path.join(d, p)) for p in sorted(os.listdir(d))}


def test_missing_and_truncated(tmp_path, checkpoint_file):
    with pytest.raises(CheckpointError, match="nope.pt.*not found"):
        load_checkpoint(tmp_path / "nope.pt")
    data = open(checkpoint_file, "rb").read()
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(data[: len(data) // 2])
    before = _dir_state(tmp_path)
    with pytest.raises(CheckpointError, match="trunc.pt.*(corrupt|truncated)"):
        load_checkpoint(trunc)
    with pytest.raises(CheckpointError, match="trunc.pt"):
        make_runner().load(str(trunc))
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty.pt"):
        load_checkpoint(tmp_path / "empty.pt")
    before["empty.pt"] = file_digest(tmp_path / "empty.pt")
    assert _dir_state(tmp_path) == before


def test_code_payload_is_refused_and_not_run(tmp_path, checkpoint_file):
    # the payload is live: a plain unpickler runs it
    control = tmp_path / "control_marker"
    pickle.loads(pickle.dumps(_Payload(control))).close()
    assert control.exists()

    marker = tmp_path / "pwned_marker"
    state = load_checkpoint(checkpoint_file)
    state["infos"] = {"evil": _Payload(marker)}
    evil_zip = tmp_path / "evil.pt"
    torch.save(state, evil_zip)                       # torch's zip format
    evil_raw = tmp_path / "evil_raw.pt"
    evil_raw.write_bytes(pickle.dumps({"actor_state_dict": _Payload(marker)}))  # a bare pickle
    before = _dir_state(tmp_path)
    for f in (evil_zip, evil_raw):
        with pytest.raises(CheckpointError, match=f"{f.name}.*refused"):
            load_checkpoint(f)
        with pytest.raises(CheckpointError, match=f.name):
            make_runner().load(str(f))
    assert not marker.exists()
    assert _dir_state(tmp_path) == before


def test_missing_keys_and_wrong_architecture(tmp_path, checkpoint_file):
    state = load_checkpoint(checkpoint_file)
    del state["optimizer_state_dict"]
    partial = tmp_path / "partial.pt"
    torch.save(state, partial)
    with pytest.raises(CheckpointError, match="partial.pt.*missing keys.*optimizer_state_dict"):
        make_runner().load(str(partial))
    make_runner().load(str(partial), load_cfg={"actor": True})  # an inference load needs only the actor

    cfg = small_cfg()
    cfg["actor"]["hidden_dims"] = [128, 32]
    other = make_runner(cfg=cfg)
    before_w = {k: v.clone() for k, v in other.alg.actor.state_dict().items()}
    with pytest.raises(CheckpointError) as e:
        other.load(str(checkpoint_file))
    msg = str(e.value)
    assert checkpoint_file.name in msg and "'mlp.2.weight'" in msg
    assert "(64, 128)" in msg and "(32, 128)" in msg
    assert all(torch.equal(v, other.alg.actor.state_dict()[k]) for k, v in before_w.items())  # untouched


def test_atomic_save_keeps_old_file_on_failure(tmp_path, checkpoint_file, monkeypatch):
    target = tmp_path / "model.pt"
    target.write_bytes(open(checkpoint_file, "rb").read())
    digest = file_digest(target)
    runner = make_runner()

    def exploding_save(obj, f, *a, **k):
        f.write(b"partial bytes")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", exploding_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint_atomic(runner, target)
    assert file_digest(target) == digest
    assert os.listdir(tmp_path) == ["model.pt"]


def test_build_actor_without_runner():
    env = SyntheticNavEnv()
    actor = build_actor(env.get_observations(), small_cfg())
    assert isinstance(actor, AuxCNNModel)
    assert actor.predict_aux(env.get_observations()).shape == (4, 3)


def test_network_size_is_a_config_field_and_checkpoints_keep_it(tmp_path):
    """``--set train.hidden_dims=[..] train.feature_dim=..`` sizes actor and critic; a checkpoint of the larger
    network loads again (from its runner config, and from its stored train config alone) and acts the same."""
    from warpcrowd.cli import apply_overrides
    from warpcrowd.config import ConfigError
    from warpcrowd.evaluation import load_policy

    cfg = WarpCrowdConfig(num_envs=1, device="cpu")
    apply_overrides(cfg, ["train.hidden_dims=[48,40,8]", "train.feature_dim=24", "train.num_steps_per_env=8",
                          "train.num_learning_epochs=2", "train.num_mini_batches=2"])
    assert cfg.train.hidden_dims == (48, 40, 8) and all(type(w) is int for w in cfg.train.hidden_dims)
    runner_cfg = make_runner_cfg(cfg.train)
    assert runner_cfg["actor"]["hidden_dims"] == [48, 40, 8] and runner_cfg["critic"]["feature_dim"] == 24
    runner = make_runner(cfg=runner_cfg)
    for model, out in ((runner.alg.actor, 3), (runner.alg.critic, 1)):
        widths = [m.out_features for m in model.mlp.modules() if isinstance(m, torch.nn.Linear)]
        assert widths == [48, 40, 8, out]
        assert model.cnns["depth"].bottleneck.out_features == 24
    ckpt = tmp_path / "model_0.pt"
    runner.save(str(ckpt))
    obs = runner.env.get_observations()
    expected = runner.alg.actor(obs, stochastic_output=False).detach()
    torch.testing.assert_close(load_policy(ckpt, runner.env)(obs), expected)
    # an older checkpoint without infos["runner_cfg"]: the actor is rebuilt from the stored train config
    state = load_checkpoint(str(ckpt), map_location="cpu", required_keys=("actor_state_dict",))
    from warpcrowd.device import code_digest
    assert state["infos"]["code_sha256"] == code_digest()          # the code that trained it, from disk
    del state["infos"]["runner_cfg"]
    state["infos"]["warpcrowd_cfg"] = cfg.to_dict()
    torch.save(state, tmp_path / "model_1.pt")
    torch.testing.assert_close(load_policy(tmp_path / "model_1.pt", runner.env)(obs), expected)
    # the default train config still builds the paper's (128, 64) MLP
    assert make_runner_cfg(TrainConfig())["actor"]["hidden_dims"] == [128, 64]
    for bad, field in (("[64.5]", r"train\.hidden_dims\[0\]"), ("[]", r"train\.hidden_dims"),
                       ("[64,0]", r"train\.hidden_dims\[1\]")):
        with pytest.raises(ConfigError, match=field):
            apply_overrides(WarpCrowdConfig(num_envs=1, device="cpu"), [f"train.hidden_dims={bad}"])
    with pytest.raises(ConfigError, match=r"train\.feature_dim"):
        apply_overrides(WarpCrowdConfig(num_envs=1, device="cpu"), ["train.feature_dim=-1"])
