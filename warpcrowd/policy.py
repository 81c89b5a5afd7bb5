"""Policy network, PPO with the auxiliary distance loss, the rsl-rl runner config, and policy export.

The network follows the paper (DESIGN.md, "network" and "auxiliary outputs" rows): a small CNN over the
depth history (the K frames are the CNN's input channels), its features downsampled by a linear
bottleneck and fused with the 1-D groups (robot state, waypoints, contact), then a shallow MLP. From the
same CNN features an auxiliary head predicts three normalised distances (nearest wall left, right,
nearest human in view); it is trained jointly with PPO and never used for control.

Pieces (all resolved by rsl-rl 5.5.1 through ``class_name`` strings):

* :class:`WarpCrowdCNNModel` - rsl-rl ``CNNModel`` with a linear bottleneck after each CNN and a guard for
  rsl-rl's image-only normalizer crash. Used for the critic.
* :class:`AuxCNNModel` - the actor: the above plus ``aux_head`` and :meth:`AuxCNNModel.predict_aux`.
  rsl-rl's export wrappers copy only ``obs_normalizer``, ``cnns``, ``mlp`` and the distribution's
  deterministic output, so the aux head is not in the TorchScript/ONNX files (checked in the tests).
* :class:`PPOAux` - PPO whose loss is ``ppo_loss + aux_loss_coef * mse(predict_aux(obs), obs[aux_targets])``,
  one backward pass per mini-batch (a truly joint loss).
* :func:`make_runner_cfg` - the ``OnPolicyRunner`` config dict built from :class:`~warpcrowd.config.TrainConfig`.
* :func:`build_actor` - the actor of a runner config (e.g. a checkpoint's); its ``class_name`` strings must be in
  :data:`ACTOR_CLASSES` / :data:`DISTRIBUTION_CLASSES` (a checkpoint never names code to import).
* :func:`export_policy` / :func:`onnx_actions` - atomic TorchScript + ONNX export and ONNX Runtime inference.

Success looks like: ``WarpCrowdRunner(env, make_runner_cfg(cfg.train), log_dir).learn(n)`` logs
``Loss/aux`` falling, and ``export_policy(runner, dir)`` writes ``policy.pt`` / ``policy.onnx`` whose
actions match ``runner.get_inference_policy()`` to 1e-4.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
import torch.nn as nn
from tensordict import TensorDict

from rsl_rl.algorithms import PPO
from rsl_rl.models import CNNModel
from rsl_rl.modules import MLP
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.modules import distribution as _rsl_distribution
from rsl_rl.utils import resolve_nn_activation

from warpcrowd.config import TrainConfig

ACTOR_GROUPS: tuple[str, ...] = ("depth", "state", "waypoints", "contact")
CRITIC_GROUPS: tuple[str, ...] = ACTOR_GROUPS + ("privileged",)
AUX_TARGETS_KEY = "aux_targets"
EXPERT_ACTIONS_KEY = "expert_actions"   # the imitation loss's labels (train.imitation_coef; warpcrowd.task)
AUX_DIM = 3  # nearest wall left, nearest wall right, nearest human in view (normalised to [0, 1])

# Depth history (B, K, 48, 64) -> (B, 16, 22, 30) -> (B, 32, 10, 14) -> (B, 32, 4, 6) -> 768 -> bottleneck 64.
# No global pooling: the aux targets (wall left vs right) need the image's left/right layout, which a global
# average would erase; the linear bottleneck does the downsampling instead.
DEFAULT_CNN_CFG: dict[str, Any] = {
    "output_channels": [16, 32, 32],
    "kernel_size": [5, 3, 3],
    "stride": [2, 2, 2],
    "activation": "elu",
    "global_pool": "none",
    "flatten": True,
}
DEFAULT_FEATURE_DIM = TrainConfig.feature_dim      # the sizes' defaults live in the config (train.hidden_dims,
DEFAULT_HIDDEN_DIMS = TrainConfig.hidden_dims      # train.feature_dim), which checkpoints and --set reach
DEFAULT_AUX_HIDDEN_DIMS = (32,)


# --------------------------------------------------------------------------------------------- models


class DepthEncoder(nn.Module):
    """rsl-rl ``CNN`` followed by a linear bottleneck: (B, K, H, W) -> (B, feature_dim).

    Exposes ``output_dim`` / ``output_channels`` like ``rsl_rl.modules.CNN`` so ``CNNModel`` and its export
    wrappers treat it as a flattened CNN.
    """

    def __init__(self, cnn: nn.Module, feature_dim: int, activation: str = "elu") -> None:
        super().__init__()
        if cnn.output_channels is not None:
            raise ValueError("DepthEncoder needs a flattened CNN (cnn_cfg flatten=True).")
        self.cnn = cnn
        self.bottleneck = nn.Linear(int(cnn.output_dim), int(feature_dim))
        self.activation = resolve_nn_activation(activation)
        self.output_dim: int = int(feature_dim)
        self.output_channels: None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.activation(self.bottleneck(self.cnn(x)))


class WarpCrowdCNNModel(CNNModel):
    """rsl-rl ``CNNModel`` with a linear bottleneck after each image encoder (``feature_dim``; 0/None = off).

    Also turns ``obs_normalization`` off (with a warning) when the observation set has no 1-D group:
    rsl-rl 5.5.1 crashes in ``update_normalization`` (``torch.cat`` of an empty list) in that case.
    CNN encoders are never shared (``cnns`` must be None): rsl-rl's ``share_cnn_encoders`` puts the shared
    parameters into Adam twice, so they would get two updates per step.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: Sequence[int] = DEFAULT_HIDDEN_DIMS,
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        cnn_cfg: dict | None = None,
        cnns: nn.ModuleDict | dict | None = None,
        feature_dim: int | None = DEFAULT_FEATURE_DIM,
    ) -> None:
        if cnns is not None:
            raise ValueError(
                f"{type(self).__name__} does not share CNN encoders (leave algorithm.share_cnn_encoders off): "
                "rsl-rl 5.5.1 would put the shared parameters into the optimizer twice."
            )
        groups_1d = [g for g in obs_groups[obs_set] if obs[g].dim() == 2]
        if obs_normalization and not groups_1d:
            warnings.warn(
                f"observation set {obs_set!r} has no 1-D group; obs_normalization switched off "
                "(rsl-rl 5.5.1 crashes normalizing an image-only set)",
                stacklevel=2,
            )
            obs_normalization = False
        # Plain attributes may be set before nn.Module.__init__ (CNNModel does the same with cnn_latent_dim);
        # _get_latent_dim(), called inside the parent constructor, needs this one.
        self.feature_dim = int(feature_dim) if feature_dim else 0
        super().__init__(
            obs,
            obs_groups,
            obs_set,
            output_dim,
            hidden_dims=list(hidden_dims),
            activation=activation,
            obs_normalization=obs_normalization,
            distribution_cfg=distribution_cfg,
            cnn_cfg=dict(DEFAULT_CNN_CFG) if cnn_cfg is None else cnn_cfg,
        )
        if self.feature_dim:
            for g in self.obs_groups_2d:
                self.cnns[g] = DepthEncoder(self.cnns[g], self.feature_dim, activation)
            self.cnn_latent_dim = self.feature_dim * len(self.obs_groups_2d)

    def _get_latent_dim(self) -> int:
        if self.feature_dim:
            return self.obs_dim + self.feature_dim * len(self.obs_groups_2d)
        return super()._get_latent_dim()

    def cnn_features(self, obs: TensorDict) -> torch.Tensor:
        """Concatenated (bottlenecked) features of all image groups, (B, cnn_latent_dim)."""
        return torch.cat([self.cnns[g](obs[g]) for g in self.obs_groups_2d], dim=-1)


class AuxCNNModel(WarpCrowdCNNModel):
    """The actor: :class:`WarpCrowdCNNModel` plus an auxiliary distance head on the CNN features.

    ``aux_head``: MLP ``cnn_latent_dim -> aux_hidden_dims -> aux_dim`` with a sigmoid output (the targets are
    distances normalised to [0, 1]). It is an attribute of the actor, so it is in PPO's optimizer and in the
    multi-GPU gradient reduction, and it is saved in ``actor_state_dict``; rsl-rl's ``as_jit``/``as_onnx``
    leave it out.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: Sequence[int] = DEFAULT_HIDDEN_DIMS,
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        cnn_cfg: dict | None = None,
        cnns: nn.ModuleDict | dict | None = None,
        feature_dim: int | None = DEFAULT_FEATURE_DIM,
        aux_dim: int = AUX_DIM,
        aux_hidden_dims: Sequence[int] = DEFAULT_AUX_HIDDEN_DIMS,
        aux_sigmoid: bool = True,
    ) -> None:
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
                         distribution_cfg, cnn_cfg, cnns, feature_dim)
        self.aux_dim = int(aux_dim)
        self.aux_head = MLP(self.cnn_latent_dim, self.aux_dim, list(aux_hidden_dims), activation,
                            last_activation="sigmoid" if aux_sigmoid else None)

    def predict_aux(self, obs: TensorDict) -> torch.Tensor:
        """Auxiliary distances (B, aux_dim) predicted from the CNN features of ``obs``."""
        return self.aux_head(self.cnn_features(obs))


def aux_parameters(model: nn.Module) -> list[nn.Parameter]:
    """Parameters of ``model.aux_head`` (empty if it has none)."""
    head = getattr(model, "aux_head", None)
    return list(head.parameters()) if head is not None else []


# ------------------------------------------------------------------------------------------------ PPO


class PPOAux(PPO):
    """PPO with the auxiliary distance loss added to the PPO loss of every mini-batch.

    Extra config keys (``algorithm`` dict): ``aux_loss_coef`` (weight of the MSE; 0 = the aux loss is only
    measured and logged) and ``aux_targets_key`` (the observation group holding the targets). The targets
    ride along in the rollout storage like any group (rsl-rl stores every group of the TensorDict), but
    they must not be an input of the actor.

    With ``imitation_coef`` > 0 every mini-batch also adds that weight x the mean squared difference between
    the actor's mean action and the planner's (the ``imitation_key`` group, stored like the aux targets:
    labels of the states the policy itself visited, as in DAgger); the weight falls linearly to 0 over the
    first ``imitation_iterations`` updates (0: constant). ``updates_done`` counts them (``WarpCrowdRunner.load``
    sets it on a resume).
    """

    def __init__(self, actor, critic, storage, *, aux_loss_coef: float = 1.0,
                 aux_targets_key: str = AUX_TARGETS_KEY, imitation_coef: float = 0.0,
                 imitation_iterations: int = 0, imitation_key: str = EXPERT_ACTIONS_KEY, **kwargs) -> None:
        super().__init__(actor, critic, storage, **kwargs)
        if self._raw_actor.is_recurrent:  # predict_aux would need the padded-trajectory masks
            raise NotImplementedError("PPOAux supports feed-forward actors only")
        if not callable(getattr(self._raw_actor, "predict_aux", None)):
            raise TypeError(f"PPOAux needs an actor with predict_aux(obs) (e.g. AuxCNNModel); got "
                            f"{type(self._raw_actor).__name__}")
        if aux_targets_key not in storage.observations.keys():
            raise ValueError(f"PPOAux: the environment's observations have no {aux_targets_key!r} group; "
                             f"available: {list(storage.observations.keys())}")
        actor_inputs = list(getattr(self._raw_actor, "obs_groups", [])) + \
            list(getattr(self._raw_actor, "obs_groups_2d", []))
        if aux_targets_key in actor_inputs:
            raise ValueError(f"PPOAux: {aux_targets_key!r} is an input of the actor; the labels would leak "
                             "into the policy. Remove it from obs_groups['actor'].")
        target_dim = storage.observations[aux_targets_key].shape[-1]
        head_dim = getattr(self._raw_actor, "aux_dim", target_dim)
        if target_dim != head_dim:
            raise ValueError(f"PPOAux: {aux_targets_key!r} has {target_dim} values per env, the actor's aux "
                             f"head predicts {head_dim}")
        if aux_loss_coef < 0:
            raise ValueError(f"aux_loss_coef must be >= 0, got {aux_loss_coef}")
        self.aux_loss_coef = float(aux_loss_coef)
        self.aux_targets_key = aux_targets_key
        if imitation_coef < 0 or imitation_iterations < 0:
            raise ValueError(f"imitation_coef and imitation_iterations must be >= 0, got {imitation_coef}, "
                             f"{imitation_iterations}")
        if imitation_coef > 0:
            if imitation_key not in storage.observations.keys():
                raise ValueError(f"PPOAux: imitation_coef > 0 needs the {imitation_key!r} observation group (the "
                                 "environment computes it with train.imitation_coef > 0); available: "
                                 f"{list(storage.observations.keys())}")
            if imitation_key in actor_inputs:
                raise ValueError(f"PPOAux: {imitation_key!r} is an input of the actor; the expert's actions would "
                                 "leak into the policy. Remove it from obs_groups['actor'].")
            if storage.observations[imitation_key].shape[-1] != storage.actions.shape[-1]:
                raise ValueError(f"PPOAux: {imitation_key!r} has {storage.observations[imitation_key].shape[-1]} "
                                 f"values per env, the actions {storage.actions.shape[-1]}")
        self.imitation_coef = float(imitation_coef)
        self.imitation_iterations = int(imitation_iterations)
        self.imitation_key = imitation_key
        self.updates_done = 0

    def imitation_weight(self) -> float:
        """The imitation loss's weight in the coming update (linear decay to 0 over ``imitation_iterations``)."""
        if self.imitation_iterations == 0:
            return self.imitation_coef
        return self.imitation_coef * max(0.0, 1.0 - self.updates_done / self.imitation_iterations)

    def _aux_loss(self, obs: TensorDict) -> torch.Tensor:
        pred = self.actor.predict_aux(obs)
        return (pred.float() - obs[self.aux_targets_key].float()).pow(2).mean()

    # A copy of rsl_rl 5.5.1 PPO.update (rsl_rl/algorithms/ppo.py): update() is one method with no loss
    # hook, and a separate pass after super().update() would not be a joint objective (and would skip the
    # shared gradient clipping). The only changes are marked "[aux]"; keep the rest in sync on upgrades.
    def update(self) -> dict[str, float]:
        """Run optimization epochs over stored batches and return mean losses."""
        mean_value_loss = 0
        mean_surrogate_loss = 0
        mean_entropy = 0
        mean_aux_loss = 0.0  # [aux]
        imitation_weight = self.imitation_weight()  # [aux] imitation
        mean_imitation_loss = 0.0  # [aux] imitation
        # RND loss
        mean_rnd_loss = 0 if self.rnd else None
        # Symmetry loss
        mean_symmetry_loss = 0 if self.symmetry else None

        # Get mini-batch generator
        if self.actor.is_recurrent or self.critic.is_recurrent:
            generator = self.storage.recurrent_mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)
        else:
            generator = self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)

        # Iterate over mini-batches
        for batch in generator:
            original_batch_size = batch.observations.batch_size[0]

            # Check if we should normalize advantages per mini-batch
            if self.normalize_advantage_per_mini_batch:
                with torch.no_grad():
                    batch.advantages = (batch.advantages - batch.advantages.mean()) / (batch.advantages.std() + 1e-8)  # type: ignore

            # Perform symmetric augmentation if enabled
            if self.symmetry:
                self.symmetry.augment_batch(batch, original_batch_size)

            # Optionally use mixed precision for the forward pass and loss computation
            with torch.amp.autocast(  # type: ignore
                device_type=torch.device(self.device).type, enabled=self.use_mixed_precision, dtype=torch.bfloat16
            ):
                # Recompute actions log prob and entropy for current batch of transitions
                # Note: We need to do this because we updated the policy with new parameters
                self.actor(
                    batch.observations,
                    masks=batch.masks,
                    hidden_state=batch.hidden_states[0],
                    stochastic_output=True,
                )
                actions_log_prob = self.actor.get_output_log_prob(batch.actions)  # type: ignore
                values = self.critic(batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[1])
                # Note: We only keep the following tensors for the original samples in case of symmetry augmentation
                distribution_params = tuple(p[:original_batch_size] for p in self.actor.output_distribution_params)
                entropy = self.actor.output_entropy[:original_batch_size]

                # Compute KL divergence and adapt the learning rate
                if self.desired_kl is not None and self.schedule == "adaptive":
                    with torch.inference_mode():
                        kl = self.actor.get_kl_divergence(batch.old_distribution_params, distribution_params)  # type: ignore
                        kl_mean = torch.mean(kl)

                        # Reduce the KL divergence across all GPUs
                        if self.is_multi_gpu:
                            torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
                            kl_mean /= self.gpu_world_size

                        # Update the learning rate only on the main process
                        if self.gpu_global_rank == 0:
                            if kl_mean > self.desired_kl * 2.0:
                                self.learning_rate = max(1e-5, self.learning_rate / 1.5)
                            elif kl_mean < self.desired_kl / 2.0 and kl_mean > 0.0:
                                self.learning_rate = min(1e-2, self.learning_rate * 1.5)

                        # Update the learning rate for all GPUs
                        if self.is_multi_gpu:
                            lr_tensor = torch.tensor(self.learning_rate, device=self.device)
                            torch.distributed.broadcast(lr_tensor, src=0)
                            self.learning_rate = lr_tensor.item()

                        # Update the learning rate for all parameter groups
                        for param_group in self.optimizer.param_groups:
                            param_group["lr"] = self.learning_rate

                # Surrogate loss
                ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))  # type: ignore
                surrogate = -torch.squeeze(batch.advantages) * ratio  # type: ignore
                surrogate_clipped = -torch.squeeze(batch.advantages) * torch.clamp(  # type: ignore
                    ratio, 1.0 - self.clip_param, 1.0 + self.clip_param
                )
                surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()

                # Value function loss
                if self.use_clipped_value_loss:
                    value_clipped = batch.values + (values - batch.values).clamp(-self.clip_param, self.clip_param)
                    value_losses = (values - batch.returns).pow(2)
                    value_losses_clipped = (value_clipped - batch.returns).pow(2)
                    value_loss = torch.max(value_losses, value_losses_clipped).mean()
                else:
                    value_loss = (batch.returns - values).pow(2).mean()

                loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy.mean()

                # [aux] Auxiliary distance loss on the original (non-augmented) samples: mirrored copies would
                # need mirrored labels, which the symmetry functions do not know about.
                aux_obs = batch.observations[:original_batch_size]
                if self.aux_loss_coef > 0.0:
                    aux_loss = self._aux_loss(aux_obs)
                    loss = loss + self.aux_loss_coef * aux_loss
                else:  # measured for the log only
                    with torch.no_grad():
                        aux_loss = self._aux_loss(aux_obs)
                if self.imitation_coef > 0.0:  # [aux] imitation: the actor's mean (this forward pass) vs the planner
                    imitation_loss = (self.actor.output_mean[:original_batch_size].float()  # [aux] imitation
                                      - aux_obs[self.imitation_key].float()).pow(2).mean()  # [aux] imitation
                    loss = loss + imitation_weight * imitation_loss  # [aux] imitation
                    mean_imitation_loss += imitation_loss.item()  # [aux] imitation

                # RND loss
                rnd_loss = self.rnd.compute_loss(batch.observations[:original_batch_size]) if self.rnd else None  # type: ignore

                # Symmetry loss
                if self.symmetry:
                    symmetry_loss = self.symmetry.compute_loss(self.actor, batch, original_batch_size)
                    if self.symmetry.use_mirror_loss:
                        loss = loss + self.symmetry.mirror_loss_coeff * symmetry_loss

            # Compute the gradients for PPO
            self.optimizer.zero_grad()
            loss.backward()
            # Compute the gradients for RND
            if self.rnd:
                self.rnd.optimizer.zero_grad()
                rnd_loss.backward()

            # Collect gradients from all GPUs
            if self.is_multi_gpu:
                self.reduce_parameters()

            # Apply the gradients for PPO
            nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
            self.optimizer.step()
            # Apply the gradients for RND
            if self.rnd:
                self.rnd.optimizer.step()

            # Store the losses
            mean_value_loss += value_loss.item()
            mean_surrogate_loss += surrogate_loss.item()
            mean_entropy += entropy.mean().item()
            mean_aux_loss += aux_loss.item()  # [aux]
            # RND loss
            if mean_rnd_loss is not None:
                mean_rnd_loss += rnd_loss.item()
            # Symmetry loss
            if mean_symmetry_loss is not None:
                mean_symmetry_loss += symmetry_loss.item()

        # Update the normalizers
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)  # type: ignore
        self.critic.update_normalization(obs)  # type: ignore
        if self.rnd:
            self.rnd.update_normalization(obs)  # type: ignore

        # Divide the losses by the number of updates
        num_updates = self.num_learning_epochs * self.num_mini_batches
        mean_value_loss /= num_updates
        mean_surrogate_loss /= num_updates
        mean_entropy /= num_updates
        mean_aux_loss /= num_updates  # [aux]
        if mean_rnd_loss is not None:
            mean_rnd_loss /= num_updates
        if mean_symmetry_loss is not None:
            mean_symmetry_loss /= num_updates

        # Construct the loss dictionary
        loss_dict = {
            "value": mean_value_loss,
            "surrogate": mean_surrogate_loss,
            "entropy": mean_entropy,
            "aux": mean_aux_loss,  # [aux] logged as Loss/aux
        }
        if self.imitation_coef > 0.0:  # [aux] imitation: Loss/imitation and the weight it had, Loss/imitation_weight
            loss_dict["imitation"] = mean_imitation_loss / num_updates  # [aux] imitation
            loss_dict["imitation_weight"] = imitation_weight  # [aux] imitation
        self.updates_done += 1  # [aux] imitation
        if self.rnd:
            loss_dict["rnd"] = mean_rnd_loss
        if self.symmetry:
            loss_dict["symmetry"] = mean_symmetry_loss

        # Clear the storage
        self.storage.clear()

        return loss_dict


# --------------------------------------------------------------------------------------- runner config


def make_runner_cfg(
    train_cfg: TrainConfig,
    obs_groups_actor: Sequence[str] | None = None,
    obs_groups_critic: Sequence[str] | None = None,
    *,
    run_name: str = "warpcrowd",
    logger: str | dict = "tensorboard",
    init_std: float = 0.5,
    cnn_cfg: dict | None = None,
    check_for_nan: bool = True,
    torch_compile_mode: str | None = None,
) -> dict:
    """The ``OnPolicyRunner`` config (plain data; every class is a ``"module:Class"`` string).

    Group names only; their dimensions are read from the environment's first observation TensorDict when
    the runner builds the models. ``aux_targets`` must not be in either set (the critic could use it as a
    privileged input, but by default it sees only the ``privileged`` group on top of the actor's inputs).
    ``obs_groups_actor`` defaults to ``ACTOR_GROUPS``, plus ``privileged`` with ``train_cfg.privileged_actor`` and
    ``attention`` with ``train_cfg.actor_sees_attention``;
    ``obs_groups_critic`` to ``CRITIC_GROUPS``, plus ``attention`` with ``train_cfg.critic_sees_attention`` or
    ``train_cfg.actor_sees_attention``.
    The network's size is ``train_cfg.hidden_dims`` / ``train_cfg.feature_dim`` (``--set train.hidden_dims=...``).
    """
    if not isinstance(train_cfg, TrainConfig):
        raise TypeError(f"train_cfg must be a TrainConfig, got {type(train_cfg).__name__}")
    train_cfg.validate()
    if obs_groups_actor is None:
        obs_groups_actor = ACTOR_GROUPS + (("privileged",) if train_cfg.privileged_actor else ()) \
            + (("attention",) if train_cfg.actor_sees_attention else ())
    if obs_groups_critic is None:
        sees = train_cfg.critic_sees_attention or train_cfg.actor_sees_attention   # the critic knows what the actor knows
        obs_groups_critic = CRITIC_GROUPS + (("attention",) if sees else ())
    if AUX_TARGETS_KEY in obs_groups_actor:
        raise ValueError(f"{AUX_TARGETS_KEY!r} is a label, not an actor input")
    if not (0.0 < init_std < 10.0):
        raise ValueError(f"init_std={init_std} out of range (0, 10)")
    cnn = dict(DEFAULT_CNN_CFG) if cnn_cfg is None else dict(cnn_cfg)
    model_common = {
        "hidden_dims": list(train_cfg.hidden_dims),
        "activation": "elu",
        "obs_normalization": True,  # 1-D groups only (rsl-rl never normalizes images; depth is already in [0, 1])
        "cnn_cfg": cnn,
        "feature_dim": int(train_cfg.feature_dim),
    }
    return {
        "num_steps_per_env": train_cfg.num_steps_per_env,
        "save_interval": train_cfg.save_interval,
        "run_name": run_name,
        "logger": logger,
        "check_for_nan": bool(check_for_nan),
        "torch_compile_mode": torch_compile_mode,
        "obs_groups": {"actor": list(obs_groups_actor), "critic": list(obs_groups_critic)},
        "algorithm": {
            "class_name": "warpcrowd.policy:PPOAux",
            "learning_rate": train_cfg.learning_rate,
            "num_learning_epochs": train_cfg.num_learning_epochs,
            "num_mini_batches": train_cfg.num_mini_batches,
            "clip_param": 0.2,
            "gamma": train_cfg.gamma,
            "lam": train_cfg.lam,
            "value_loss_coef": 1.0,
            "entropy_coef": train_cfg.entropy_coef,
            "max_grad_norm": 1.0,
            "optimizer": "adam",
            "use_clipped_value_loss": True,
            "schedule": "adaptive",
            "desired_kl": train_cfg.desired_kl,
            "normalize_advantage_per_mini_batch": False,
            "use_mixed_precision": bool(train_cfg.mixed_precision),
            "share_cnn_encoders": False,  # shared encoders get two Adam steps per update in 5.5.1
            "aux_loss_coef": train_cfg.aux_loss_coef,
            "aux_targets_key": AUX_TARGETS_KEY,
            "imitation_coef": train_cfg.imitation_coef,
            "imitation_iterations": train_cfg.imitation_iterations,
            "imitation_key": EXPERT_ACTIONS_KEY,
            "symmetry_cfg": {
                "data_augmentation_func": "warpcrowd.mirror:augment",
                "use_data_augmentation": bool(train_cfg.mirror_augmentation),
                "use_mirror_loss": train_cfg.mirror_loss_coef > 0.0,
                "mirror_loss_coeff": float(train_cfg.mirror_loss_coef),
            } if train_cfg.mirror_augmentation or train_cfg.mirror_loss_coef > 0.0 else None,
        },
        "actor": {
            "class_name": "warpcrowd.policy:AuxCNNModel",
            **model_common,
            "aux_dim": AUX_DIM,
            "aux_hidden_dims": list(DEFAULT_AUX_HIDDEN_DIMS),
            # log-std keeps sigma > 0 without clamping; actions are clamped to [-1, 1] by the env
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": float(init_std), "std_type": "log"},
        },
        "critic": {"class_name": "warpcrowd.policy:WarpCrowdCNNModel", **model_common},
    }


# The classes a runner config (e.g. a checkpoint's ``infos["runner_cfg"]``) may name for the actor and its action
# distribution. A checkpoint is data: its config names one of these or is refused, so that loading it never imports
# or calls anything else (rsl-rl's resolve_class would import any "module:attr" and call it).
ACTOR_CLASSES: dict[str, type] = {
    "warpcrowd.policy:AuxCNNModel": AuxCNNModel,
    "warpcrowd.policy:WarpCrowdCNNModel": WarpCrowdCNNModel,
}
DISTRIBUTION_CLASSES: dict[str, type] = {
    name: getattr(_rsl_distribution, name)
    for name in ("GaussianDistribution", "HeteroscedasticGaussianDistribution", "BetaDistribution")
}


def _allowed_class(value: Any, allowed: dict[str, type], field: str) -> type:
    from warpcrowd.checkpoint import CheckpointError

    if isinstance(value, str) and value in allowed:
        return allowed[value]
    if isinstance(value, type) and value in allowed.values():
        return value
    raise CheckpointError(f"runner config field {field} is {value!r}, not one of the allowed classes "
                          f"{sorted(allowed)}; refused (nothing was imported or called)")


def build_actor(obs: TensorDict, runner_cfg: dict, num_actions: int = 3) -> nn.Module:
    """Build the actor of ``runner_cfg`` from an observation TensorDict, without an env or a runner.

    ``actor.class_name`` must be one of :data:`ACTOR_CLASSES` and ``actor.distribution_cfg.class_name`` one of
    :data:`DISTRIBUTION_CLASSES`, else a :class:`~warpcrowd.checkpoint.CheckpointError` names the field and the
    allowed values before anything is resolved (the config may come from an untrusted checkpoint).
    """
    from warpcrowd.checkpoint import CheckpointError

    actor_cfg = runner_cfg["actor"]
    if not isinstance(actor_cfg, dict):
        raise CheckpointError(f"runner config field actor is a {type(actor_cfg).__name__}, not a mapping")
    cls = _allowed_class(actor_cfg.get("class_name"), ACTOR_CLASSES, "actor.class_name")
    kwargs = {k: copy.deepcopy(v) for k, v in actor_cfg.items() if k != "class_name"}
    dist = kwargs.get("distribution_cfg")
    if dist is not None:
        if not isinstance(dist, dict):
            raise CheckpointError(f"runner config field actor.distribution_cfg is a {type(dist).__name__}, "
                                  "not a mapping")
        # the class itself, not its name: rsl-rl's MLPModel then resolves nothing from a string
        kwargs["distribution_cfg"] = {**dist, "class_name": _allowed_class(
            dist.get("class_name"), DISTRIBUTION_CLASSES, "actor.distribution_cfg.class_name")}
    return cls(obs, {"actor": list(runner_cfg["obs_groups"]["actor"])}, "actor", num_actions, **kwargs)


# ------------------------------------------------------------------------------------------- export


def actor_io(actor: nn.Module) -> dict:
    """Input layout of the exported actor: 1-D groups (concatenated in this order into ``obs``), image groups."""
    io = {
        "obs_groups_1d": list(actor.obs_groups),
        "obs_dim_1d": int(actor.obs_dim),
        "obs_groups_2d": list(actor.obs_groups_2d),
        "obs_shapes_2d": [[int(c), int(h), int(w)] for c, (h, w) in zip(actor.obs_channels_2d, actor.obs_dims_2d)],
        "output": "actions",
    }
    if getattr(actor, "mirrored", False):       # warpcrowd.mirror.MirroredActor: for a crowd that keeps left
        io["mirrored"] = True
    if getattr(actor, "ensemble_size", 1) > 1:  # warpcrowd.ensemble.EnsembleActor: the mean of several actors
        io["ensemble_size"] = int(actor.ensemble_size)
    return io


def check_exported_io(io: dict, obs: TensorDict, path: str | os.PathLike = "<export>") -> None:
    """Raise :class:`~warpcrowd.checkpoint.CheckpointError` if an export's recorded input layout ``io``
    (:func:`actor_io`) does not fit the observation TensorDict ``obs``: a group it reads that ``obs`` lacks, an
    image group of another shape (both shapes named), or 1-D groups of another total width."""
    from warpcrowd.checkpoint import CheckpointError

    where = f"exported policy {os.fspath(path)!r}"
    try:
        groups_1d, groups_2d = list(io["obs_groups_1d"]), list(io["obs_groups_2d"])
        shapes_2d = [tuple(int(v) for v in s) for s in io["obs_shapes_2d"]]
        dim_1d = int(io["obs_dim_1d"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: its recorded input layout (warpcrowd_io.json) is malformed ({e!r})") from e
    have = list(obs.keys())
    missing = [g for g in groups_1d + groups_2d if g not in have]
    if missing:
        raise CheckpointError(f"{where}: reads observation groups {missing} that the environment does not have "
                              f"(it has {have})")
    for g, shape in zip(groups_2d, shapes_2d):
        here = tuple(int(v) for v in obs[g].shape[1:])
        if here != shape:
            raise CheckpointError(f"{where}: input group {g!r} has shape {here} in this environment, the export "
                                  f"reads {shape} (run it with the camera settings it was trained with)")
    widths = {g: tuple(int(v) for v in obs[g].shape[1:]) for g in groups_1d}
    if any(len(w) != 1 for w in widths.values()) or sum(w[0] for w in widths.values()) != dim_1d:
        raise CheckpointError(f"{where}: its 1-D input groups have shapes {widths} in this environment, "
                              f"{sum(w[0] for w in widths.values() if len(w) == 1)} values in all; the export reads "
                              f"{dim_1d}")


def split_actor_obs(io: dict, obs: TensorDict) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """(obs_1d, [image, ...]) for the exported policy's forward, from an observation TensorDict (checked to fit
    the layout first: :func:`check_exported_io`)."""
    check_exported_io(io, obs)
    groups_1d = io["obs_groups_1d"]
    if groups_1d:
        obs_1d = torch.cat([obs[g].float() for g in groups_1d], dim=-1)
    else:
        obs_1d = torch.zeros(obs.batch_size[0], 0)
    return obs_1d, [obs[g].float() for g in io["obs_groups_2d"]]


def _fsync_replace(tmp: str, final: str) -> None:
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, final)


def export_policy(runner: OnPolicyRunner | nn.Module, out_dir: str | os.PathLike,
                  jit_name: str = "policy.pt", onnx_name: str = "policy.onnx",
                  trained_cfg: dict | None = None) -> dict[str, str]:
    """Export the actor as TorchScript and ONNX through rsl-rl's exporters; each file appears atomically.

    ``runner`` is an ``OnPolicyRunner`` or a bare actor model (the runner's export methods only use
    ``runner.alg.get_policy()``, so a bare actor is wrapped to that shape). The exports are deterministic
    (distribution mean), contain the 1-D normalizer and leave the aux head out.

    Each file is written into a temporary directory inside ``out_dir`` and moved into place with
    ``os.replace``, so a reader never sees a half-written policy. torch 2.13's ONNX exporter writes the
    weights to a ``.onnx.data`` sidecar; the model is small, so it is re-saved with the weights embedded
    (one self-contained file, one atomic rename). The input layout (group order) is stored in the ONNX
    metadata (``warpcrowd_io``) and in the TorchScript extra file ``warpcrowd_io.json``, and written as
    ``policy_io.json``. ``trained_cfg`` (``WarpCrowdConfig.to_dict()`` of the run) is stored there too, as
    ``warpcrowd_cfg``: the robot and physics the actions mean something in (with
    ``robot.heading_follows_motion`` the third action is ignored, and ``train/eval.py`` of the file must tie
    the camera as in training), read back by :func:`warpcrowd.evaluation.exported_io`.

    Returns ``{"jit": path, "onnx": path, "io": path}``.
    """
    import onnx

    if isinstance(runner, nn.Module):
        actor = runner
        runner_like: Any = SimpleNamespace(alg=SimpleNamespace(get_policy=lambda: actor))
    else:
        actor = runner.alg.get_policy()
        runner_like = runner
    io = actor_io(actor)
    if trained_cfg is not None:
        io["warpcrowd_cfg"] = trained_cfg
    io_json = json.dumps(io, sort_keys=True)
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    tmp_dir = tempfile.mkdtemp(prefix=".export-", dir=out_dir)
    was_training = actor.training
    try:
        actor.eval()  # rsl-rl's JIT exporter scripts the module in its current mode
        # TorchScript: scripted by rsl-rl, re-saved with the input layout as an extra file.
        OnPolicyRunner.export_policy_to_jit(runner_like, tmp_dir, "raw.pt")
        scripted = torch.jit.load(os.path.join(tmp_dir, "raw.pt"), map_location="cpu")
        tmp_jit = os.path.join(tmp_dir, jit_name)
        torch.jit.save(scripted, tmp_jit, _extra_files={"warpcrowd_io.json": io_json})
        # ONNX: exported by rsl-rl (opset 18, batch 1), sidecar folded back in, layout in the metadata.
        OnPolicyRunner.export_policy_to_onnx(runner_like, tmp_dir, "raw.onnx")
        model = onnx.load(os.path.join(tmp_dir, "raw.onnx"), load_external_data=True)
        onnx.external_data_helper.convert_model_from_external_data(model)
        meta = model.metadata_props.add()
        meta.key, meta.value = "warpcrowd_io", io_json
        tmp_onnx = os.path.join(tmp_dir, onnx_name)
        onnx.save_model(model, tmp_onnx, save_as_external_data=False)
        onnx.checker.check_model(tmp_onnx)
        tmp_io = os.path.join(tmp_dir, "policy_io.json")
        with open(tmp_io, "w") as f:
            f.write(io_json + "\n")

        paths = {"jit": os.path.join(out_dir, jit_name), "onnx": os.path.join(out_dir, onnx_name),
                 "io": os.path.join(out_dir, "policy_io.json")}
        _fsync_replace(tmp_jit, paths["jit"])
        _fsync_replace(tmp_onnx, paths["onnx"])
        _fsync_replace(tmp_io, paths["io"])
        stale = paths["onnx"] + ".data"  # from an export that kept the sidecar; ours never references it
        if os.path.exists(stale):
            os.remove(stale)
        return paths
    finally:
        actor.train(was_training)
        shutil.rmtree(tmp_dir, ignore_errors=True)


def onnx_session(onnx_path: str | os.PathLike, num_threads: int = 0):
    """ONNX Runtime CPU session (``num_threads`` 0 = ONNX Runtime's default, all cores)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(num_threads)
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(os.fspath(onnx_path), sess_options=opts, providers=["CPUExecutionProvider"])


def onnx_actions(onnx_path, obs_td: TensorDict) -> np.ndarray:
    """Deterministic actions (N, num_actions) of an exported ONNX policy for an observation TensorDict.

    ``onnx_path`` is a file from :func:`export_policy` (or an ``onnxruntime.InferenceSession`` of one). The
    rsl-rl ONNX export has a fixed batch size of 1, so the N rows are run one at a time.
    """
    sess = onnx_path if hasattr(onnx_path, "run") else onnx_session(onnx_path)
    meta = sess.get_modelmeta().custom_metadata_map
    if "warpcrowd_io" not in meta:
        raise ValueError("ONNX file has no warpcrowd_io metadata; export it with warpcrowd.policy.export_policy")
    io = json.loads(meta["warpcrowd_io"])
    with torch.inference_mode():
        obs_1d, obs_2d = split_actor_obs(io, obs_td.to("cpu"))
    obs_1d = obs_1d.numpy().astype(np.float32, copy=False)
    obs_2d = [x.numpy().astype(np.float32, copy=False) for x in obs_2d]
    names_2d = io["obs_groups_2d"]
    out = []
    for i in range(obs_1d.shape[0]):
        feed = {"obs": obs_1d[i:i + 1]}
        feed.update({name: x[i:i + 1] for name, x in zip(names_2d, obs_2d)})
        out.append(sess.run(["actions"], feed)[0])
    return np.concatenate(out, axis=0)
