"""Safe checkpoints for rsl-rl training: atomic writes, weights-only loads, clear errors.

rsl-rl 5.5.1's ``OnPolicyRunner.save`` calls ``torch.save(dict, path)`` straight onto the final path (a crash
mid-write leaves a truncated ``model_<it>.pt``), and ``OnPolicyRunner.load`` calls
``torch.load(path, weights_only=False)``, which runs any code a pickle carries. This module replaces both:

* :func:`save_checkpoint_atomic` writes ``<path>.<random>.tmp`` in the same directory, fsyncs it, then
  ``os.replace``s it onto ``path`` (and fsyncs the directory), so ``path`` is always either the old or the
  new complete file.
* :func:`load_checkpoint` always uses ``torch.load(..., weights_only=True)`` and turns every failure into a
  :class:`CheckpointError` naming the file: missing, truncated/corrupt, a pickle carrying code (refused;
  the payload never runs), missing keys, a TorchScript export (``policy.pt``) where an rsl-rl checkpoint
  is needed. :func:`check_state_dict` names the first entry that is not a tensor, holds NaN or inf, or whose
  shape differs from the model's; a malformed ``iter`` or saved camera config is named too. A failed load never
  modifies anything on disk, nor the model (all checks run before any ``load_state_dict``).
* :class:`WarpCrowdRunner` is an ``OnPolicyRunner`` whose ``save`` / ``load`` go through the two functions
  above; ``save`` also records the warpcrowd config, the observation group shapes and versions in
  ``infos``. Resuming restores actor, critic, optimizer state and the iteration counter.
  :meth:`WarpCrowdRunner.init_from` instead starts a new run from a checkpoint's weights only (fresh optimizer,
  iteration 0), and may add cameras: :func:`widen_camera_channels` gives the new cameras' input channels of
  the first convolution zero weights, so the warm-started policy acts exactly like the old one until it learns
  to use them.

Iteration semantics are rsl-rl's: the stored ``iter`` is the index of the last finished iteration, and a
resumed ``learn(n)`` runs indices ``iter .. iter + n - 1`` (the first resumed iteration reuses the last
index).
"""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import re
import tempfile
import zipfile
from collections.abc import Iterable, Mapping
from typing import Any

import torch
import torch.nn as nn

from rsl_rl.runners import OnPolicyRunner

REQUIRED_KEYS: tuple[str, ...] = ("actor_state_dict", "critic_state_dict", "optimizer_state_dict", "iter")
_LOAD_CFG_KEYS = {"actor": "actor_state_dict", "critic": "critic_state_dict",
                  "optimizer": "optimizer_state_dict", "iteration": "iter"}


class CheckpointError(ValueError):
    """A checkpoint that cannot be used. The message names the file and what is wrong with it."""


# ---------------------------------------------------------------------------------------------- save


def _plain(x: Any) -> Any:
    """Config data reduced to types ``torch.load(weights_only=True)`` accepts (no classes, no dataclasses)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _plain(dataclasses.asdict(x))
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if x is None:
        return None
    for t in (bool, int, float, str):  # exact builtins: subclasses (TorchVersion, np.float64) are refused
        if isinstance(x, t):
            return t(x)
    if isinstance(x, torch.Size):
        return [int(v) for v in x]
    if isinstance(x, type):
        return f"{x.__module__}:{x.__qualname__}"
    return repr(x)


def _state_of_runner(runner: OnPolicyRunner, infos: dict | None) -> dict:
    saved = runner.alg.save()
    saved["iter"] = runner.current_learning_iteration
    saved["infos"] = infos
    return saved


def save_checkpoint_atomic(runner_or_state: OnPolicyRunner | dict, path: str | os.PathLike,
                           infos: dict | None = None) -> str:
    """Write a checkpoint so that ``path`` is never partially written.

    ``runner_or_state`` is an ``OnPolicyRunner`` (saved in rsl-rl's layout: ``actor_state_dict``,
    ``critic_state_dict``, ``optimizer_state_dict``, ``iter``, ``infos``) or an already built dict
    (``infos`` is then ignored). Returns the path.
    """
    path = os.fspath(path)
    state = runner_or_state if isinstance(runner_or_state, dict) else _state_of_runner(runner_or_state, infos)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=os.path.basename(path) + ".", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # some filesystems refuse fsync on directories
        pass
    return path


# ---------------------------------------------------------------------------------------------- load


def resolve_policy_path(path: str | os.PathLike) -> str:
    """The policy file ``path`` names: a file as it is; for a directory such as ``checkpoints/h200_5m_look_tied``
    its rsl-rl checkpoint (the highest N of ``model_N.pt``), else its TorchScript export ``policy.pt``. Raises
    :class:`CheckpointError` naming the path when there is neither."""
    path = os.fspath(path)
    if os.path.isfile(path):
        return path
    if not os.path.isdir(path):
        raise CheckpointError(f"checkpoint {path!r}: no such file or directory")
    runs = [(int(m.group(1)), f) for f in os.listdir(path) if (m := re.fullmatch(r"model_(\d+)\.pt", f))]
    if runs:
        return os.path.join(path, max(runs)[1])
    if os.path.isfile(os.path.join(path, "policy.pt")):
        return os.path.join(path, "policy.pt")
    raise CheckpointError(f"checkpoint directory {path!r} holds no model_N.pt (rsl-rl checkpoint) and no policy.pt "
                          "(TorchScript export)")


def _is_torchscript_archive(path: str) -> bool:
    """A TorchScript archive (``torch.jit.save``) holds a ``code/`` folder; a ``torch.save`` checkpoint does not."""
    try:
        if not zipfile.is_zipfile(path):
            return False
        with zipfile.ZipFile(path) as z:
            return any("/code/" in n for n in z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device | None = None,
                    required_keys: Iterable[str] = REQUIRED_KEYS) -> dict:
    """``torch.load(path, weights_only=True)`` with every failure turned into a :class:`CheckpointError`.

    Only reads ``path``. ``required_keys`` are checked to be present (use ``("actor_state_dict",)`` to load
    a policy for inference).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CheckpointError(f"checkpoint {path!r}: file not found")
    if os.path.getsize(path) == 0:
        raise CheckpointError(f"checkpoint {path!r}: file is empty (truncated write?)")
    if _is_torchscript_archive(path):
        raise CheckpointError(f"checkpoint {path!r}: a TorchScript export (policy.pt from train/export.py), not an "
                              "rsl-rl checkpoint; this needs the run's model_N.pt (the export holds the deterministic "
                              "actor only: no critic, optimizer state or iteration)")
    if map_location is None and not torch.cuda.is_available():
        map_location = "cpu"                          # a checkpoint trained on a GPU loads on a CPU-only machine
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        msg = str(e)
        if "Weights only load failed" in msg or "Unsupported global" in msg or "unsupported" in msg.lower():
            found = re.search(r"GLOBAL ([\w.]+)", msg)
            what = f" (global {found.group(1)})" if found else ""
            raise CheckpointError(
                f"checkpoint {path!r}: refused, it holds pickled objects other than tensors and plain data"
                f"{what}; loaded with weights_only=True, nothing in it was executed"
            ) from e
        raise CheckpointError(f"checkpoint {path!r}: corrupt or truncated file ({msg.splitlines()[0] if msg else e!r})") from e
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError, AttributeError,
            IndexError, TypeError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CheckpointError(f"checkpoint {path!r}: corrupt or truncated file ({type(e).__name__}: {first})") from e
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path!r}: expected a dict of state dicts, got {type(state).__name__}")
    missing = [k for k in required_keys if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {path!r}: missing keys {missing}; it has {sorted(state)}")
    return state


def _non_finite(value: torch.Tensor) -> bool:
    """A floating or complex tensor holding a NaN or an infinity."""
    return (value.is_floating_point() or value.is_complex()) and not bool(torch.isfinite(value).all())


def check_tensors(state_dict: Mapping[str, Any], *, what: str = "model", path: str | os.PathLike = "<memory>") -> None:
    """Raise :class:`CheckpointError` naming the first entry of ``state_dict`` that is not a tensor (a string, a
    list, ...) or holds a NaN or an infinity (weights that would make every action NaN)."""
    path = os.fspath(path)
    if not isinstance(state_dict, Mapping):
        raise CheckpointError(f"checkpoint {path!r}: {what} state dict is a {type(state_dict).__name__}, not a mapping")
    for name, value in state_dict.items():
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f"checkpoint {path!r}: {what} state dict entry {name!r} is a "
                                  f"{type(value).__name__}, not a tensor")
        if _non_finite(value):
            raise CheckpointError(f"checkpoint {path!r}: {what} parameter {name!r} holds non-finite values "
                                  f"(NaN or inf); the weights are unusable")


def check_state_dict(model: nn.Module, state_dict: Mapping[str, Any], *, what: str = "model",
                     path: str | os.PathLike = "<memory>", strict: bool = True) -> None:
    """Raise :class:`CheckpointError` if ``state_dict`` does not fit ``model``'s architecture or holds anything
    but finite tensors (:func:`check_tensors`).

    Names the first entry that is not a tensor or is not finite, the first parameter/buffer whose shape differs
    (with both shapes); with ``strict`` also the keys missing from or unexpected in the checkpoint.
    """
    path = os.fspath(path)
    check_tensors(state_dict, what=what, path=path)
    own = model.state_dict()
    for name, value in state_dict.items():
        if name in own and tuple(value.shape) != tuple(own[name].shape):
            raise CheckpointError(
                f"checkpoint {path!r}: architecture mismatch in {what}: parameter {name!r} has shape "
                f"{tuple(value.shape)} in the checkpoint but {tuple(own[name].shape)} in the model"
            )
    if strict:
        missing = [k for k in own if k not in state_dict]
        unexpected = [k for k in state_dict if k not in own]
        if missing or unexpected:
            raise CheckpointError(
                f"checkpoint {path!r}: architecture mismatch in {what}: missing {missing[:5]}"
                f"{' ...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}"
                f"{' ...' if len(unexpected) > 5 else ''}"
            )


def check_optimizer_state(optimizer: torch.optim.Optimizer, opt_state: Mapping[str, Any], *,
                          path: str | os.PathLike = "<memory>") -> None:
    """Raise :class:`CheckpointError` if the optimizer state's parameter groups do not fit ``optimizer``."""
    path = os.fspath(path)
    try:
        saved_groups = opt_state["param_groups"]
        saved_sizes = [len(g["params"]) for g in saved_groups]
        saved_state = opt_state.get("state", {})
        if not isinstance(saved_state, Mapping) or not all(isinstance(v, Mapping) for v in saved_state.values()):
            raise TypeError("'state' is not a mapping of per-parameter mappings")
    except (KeyError, TypeError, AttributeError) as e:
        raise CheckpointError(f"checkpoint {path!r}: optimizer state is malformed ({e!r})") from e
    for i, st in saved_state.items():
        for k, v in st.items():
            if isinstance(v, torch.Tensor) and _non_finite(v):
                raise CheckpointError(f"checkpoint {path!r}: optimizer state {k!r} of parameter #{i} holds non-finite "
                                      "values (NaN or inf)")
    sizes = [len(g["params"]) for g in optimizer.param_groups]
    if saved_sizes != sizes:
        raise CheckpointError(f"checkpoint {path!r}: optimizer state has parameter groups of sizes {saved_sizes}, "
                              f"the optimizer has {sizes}")
    params = [p for g in optimizer.param_groups for p in g["params"]]
    ids = [i for g in saved_groups for i in g["params"]]
    for p, i in zip(params, ids):
        for k, v in saved_state.get(i, {}).items():
            if isinstance(v, torch.Tensor) and v.dim() > 0 and tuple(v.shape) != tuple(p.shape):
                raise CheckpointError(f"checkpoint {path!r}: optimizer state {k!r} of parameter #{i} has shape "
                                      f"{tuple(v.shape)}, the parameter has {tuple(p.shape)}")


# ------------------------------------------------------------------------------------------ warm start


def stored_warpcrowd_cfg(state: Mapping[str, Any]) -> dict | None:
    """The run's ``WarpCrowdConfig.to_dict()`` that :class:`WarpCrowdRunner` keeps in a checkpoint's
    ``infos["warpcrowd_cfg"]`` (None for a checkpoint without one)."""
    infos = state.get("infos")
    d = infos.get("warpcrowd_cfg") if isinstance(infos, dict) else None
    return d if isinstance(d, dict) else None


def camera_names(warpcrowd_cfg: Mapping[str, Any] | None,
                 path: str | os.PathLike = "<memory>") -> tuple[list[str], int]:
    """(camera names in channel order, history K) of a config dict (``to_dict()``; defaults if absent). A
    malformed value is a :class:`CheckpointError` naming the field (``warpcrowd_cfg.camera.history``, ...)."""
    where = f"checkpoint {os.fspath(path)!r}: saved config field warpcrowd_cfg.camera"
    cam = (warpcrowd_cfg or {}).get("camera", {}) if isinstance(warpcrowd_cfg, Mapping) else {}
    if not isinstance(cam, Mapping):
        raise CheckpointError(f"{where} is a {type(cam).__name__}, not a mapping")
    history = cam.get("history", 4)
    if type(history) is not int or history < 1:
        raise CheckpointError(f"{where}.history is {history!r}; expected an integer >= 1")
    extra = cam.get("extra_cameras", [])
    if not isinstance(extra, (list, tuple)) or not all(isinstance(c, str) for c in extra):
        raise CheckpointError(f"{where}.extra_cameras is {extra!r}; expected a list of camera names")
    return ["front"] + list(extra), history


def widen_camera_channels(old_state: Mapping[str, torch.Tensor], model: nn.Module, old_cameras: list[str],
                          new_cameras: list[str], history: int, *, what: str = "model",
                          path: str | os.PathLike = "<memory>") -> dict[str, torch.Tensor]:
    """``old_state`` reshaped to fit ``model``, whose depth input has more cameras than the checkpoint's.

    The depth history has channel ``k * C + c`` for frame ``k`` and camera ``c`` (DepthSensor). In each first
    convolution (``...cnn.0.weight``, in-channels ``history * C``) a camera present in both runs keeps its
    weights at its new channels; a new camera's channels get zeros, so the widened network computes exactly
    what the old one did whatever the new cameras see. Every other tensor must match in shape.
    """
    path = os.fspath(path)
    check_tensors(old_state, what=what, path=path)
    missing = [c for c in old_cameras if c not in new_cameras]
    if missing:
        raise CheckpointError(f"checkpoint {path!r}: its cameras {old_cameras} are not all in this run's "
                              f"{new_cameras} (missing {missing})")
    own = model.state_dict()
    out = {}
    for name, target in own.items():
        if name not in old_state:
            raise CheckpointError(f"checkpoint {path!r}: {what} has no parameter {name!r}")
        old = old_state[name]
        if tuple(old.shape) == tuple(target.shape):
            out[name] = old
            continue
        c_old, c_new = len(old_cameras), len(new_cameras)
        widen = (name.endswith("cnn.0.weight") and old.dim() == 4 and old.shape[1] == history * c_old
                 and target.shape[1] == history * c_new and old.shape[0] == target.shape[0]
                 and old.shape[2:] == target.shape[2:])
        if not widen:
            raise CheckpointError(f"checkpoint {path!r}: architecture mismatch in {what}: parameter {name!r} has "
                                  f"shape {tuple(old.shape)} in the checkpoint but {tuple(target.shape)} in the "
                                  f"model (only the cameras may differ: {old_cameras} -> {new_cameras})")
        w = torch.zeros_like(target)
        for k in range(history):
            for c, cam in enumerate(old_cameras):
                w[:, k * c_new + new_cameras.index(cam)] = old[:, k * c_old + c]
        out[name] = w
    return out


# -------------------------------------------------------------------------------------------- runner


class WarpCrowdRunner(OnPolicyRunner):
    """``OnPolicyRunner`` with atomic saves, weights-only loads and the run's config in every checkpoint.

    ``warpcrowd_cfg`` (a :class:`~warpcrowd.config.WarpCrowdConfig` or its dict; default: ``env.cfg`` if it
    has ``to_dict``) is stored in ``infos["warpcrowd_cfg"]``, together with ``obs_shapes`` (per-env shape
    and dtype of every observation group), ``obs_groups``, ``runner_cfg``, library versions and ``code_sha256``
    (``warpcrowd.device.code_digest``).
    """

    def __init__(self, env, train_cfg: dict, log_dir: str | None = None, device: str = "cpu",
                 warpcrowd_cfg: Any = None) -> None:
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        if warpcrowd_cfg is None and hasattr(getattr(env, "cfg", None), "to_dict"):
            warpcrowd_cfg = env.cfg
        if warpcrowd_cfg is not None and hasattr(warpcrowd_cfg, "to_dict"):
            warpcrowd_cfg = warpcrowd_cfg.to_dict()
        self.warpcrowd_cfg = _plain(warpcrowd_cfg)
        obs = env.get_observations()
        self.obs_shapes = {k: {"shape": [int(s) for s in v.shape[1:]], "dtype": str(v.dtype).replace("torch.", "")}
                           for k, v in obs.items()}
        from warpcrowd.device import code_digest
        self.code_sha256 = code_digest()      # the code that trained the weights (read once, when the run starts)

    def checkpoint_infos(self, infos: dict | None = None) -> dict:
        import rsl_rl

        out = {
            "warpcrowd_cfg": self.warpcrowd_cfg,
            "obs_shapes": self.obs_shapes,
            "obs_groups": _plain(self.cfg.get("obs_groups")),
            "runner_cfg": _plain(self.cfg),
            "versions": {"torch": torch.__version__, "rsl_rl": getattr(rsl_rl, "__version__", "5.5.1")},
            "code_sha256": self.code_sha256,
        }
        constraint = getattr(self.env, "constraint", None)
        if constraint is not None and constraint.enabled:     # the Lagrange multiplier, for --resume
            out["constraint_multiplier"] = constraint.state()
        if infos:
            out["user"] = infos
        return _plain(out)  # weights_only-loadable: plain builtins only

    def save(self, path: str, infos: dict | None = None) -> None:
        """Atomic save (same file layout as rsl-rl) plus the warpcrowd infos; uploads like rsl-rl."""
        save_checkpoint_atomic(_state_of_runner(self, self.checkpoint_infos(infos)), path)
        self.logger.save_model(path, self.current_learning_iteration)

    def init_from(self, path: str, map_location: str | None = None) -> None:
        """Start this run from the actor and critic weights of ``path`` (optimizer and iteration stay fresh).

        The checkpoint's cameras must be a subset of this run's (``camera.extra_cameras`` may add ``down`` /
        ``rear``, see :func:`widen_camera_channels`); everything else must have the same shape.
        """
        loaded = load_checkpoint(path, map_location=map_location, required_keys=("actor_state_dict", "critic_state_dict"))
        old_cams, old_k = camera_names(stored_warpcrowd_cfg(loaded), path)
        new_cams, new_k = camera_names(self.warpcrowd_cfg)
        if old_k != new_k:
            raise CheckpointError(f"checkpoint {os.fspath(path)!r}: depth history {old_k} frames, this run has {new_k}")
        states = {}
        for what, model, key in (("actor", self.alg._raw_actor, "actor_state_dict"),
                                 ("critic", self.alg._raw_critic, "critic_state_dict")):
            states[what] = widen_camera_channels(loaded[key], model, old_cams, new_cams, new_k, what=what, path=path)
        self.alg._raw_actor.load_state_dict(states["actor"])          # all checked above: nothing half-loaded
        self.alg._raw_critic.load_state_dict(states["critic"])

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True,
             map_location: str | None = None) -> dict:
        """Resume from ``path`` through :func:`load_checkpoint`; everything is checked before anything is loaded.

        Same arguments and return value (``infos``) as ``OnPolicyRunner.load``.
        """
        sel = load_cfg if load_cfg is not None else {"actor": True, "critic": True, "optimizer": True,
                                                     "iteration": True, "rnd": True}
        required = [key for flag, key in _LOAD_CFG_KEYS.items() if sel.get(flag)]
        loaded = load_checkpoint(path, map_location=map_location, required_keys=required)
        if sel.get("iteration"):
            it = loaded["iter"]
            if type(it) is not int or it < 0:
                raise CheckpointError(f"checkpoint {os.fspath(path)!r}: 'iter' is {it!r}; expected the index of the "
                                      "last finished iteration, an integer >= 0")
        infos = loaded.get("infos") or {}
        saved_groups = infos.get("obs_groups") if isinstance(infos, dict) else None
        if isinstance(saved_groups, dict):
            now = _plain(self.cfg.get("obs_groups"))
            for s in ("actor", "critic"):
                if sel.get(s) and saved_groups.get(s) != now.get(s):
                    raise CheckpointError(f"checkpoint {os.fspath(path)!r}: {s} observation groups "
                                          f"{saved_groups.get(s)} differ from this run's {now.get(s)}")
        if sel.get("actor"):
            check_state_dict(self.alg._raw_actor, loaded["actor_state_dict"], what="actor", path=path, strict=strict)
        if sel.get("critic"):
            check_state_dict(self.alg._raw_critic, loaded["critic_state_dict"], what="critic", path=path,
                             strict=strict)
        if sel.get("optimizer"):
            check_optimizer_state(self.alg.optimizer, loaded["optimizer_state_dict"], path=path)
        if sel.get("rnd") and self.alg.rnd:
            for key in ("rnd_state_dict", "rnd_optimizer_state_dict"):
                if key not in loaded:
                    raise CheckpointError(f"checkpoint {os.fspath(path)!r}: missing key {key!r} (RND is enabled)")
            check_state_dict(self.alg.rnd, loaded["rnd_state_dict"], what="rnd", path=path, strict=strict)
        constraint = getattr(self.env, "constraint", None)
        multiplier = None
        if constraint is not None and constraint.enabled and isinstance(infos, dict) \
                and "constraint_multiplier" in infos:
            raw = infos["constraint_multiplier"]
            if type(raw) not in (int, float) or not math.isfinite(raw):
                raise CheckpointError(f"checkpoint {os.fspath(path)!r}: 'infos.constraint_multiplier' is {raw!r}; "
                                      "expected a finite number")
            multiplier = float(raw)
            top = getattr(getattr(constraint, "cfg", None), "multiplier_max", math.inf)
            if not 0.0 <= multiplier <= top:
                raise CheckpointError(f"checkpoint {os.fspath(path)!r}: constraint multiplier {multiplier!r} is out "
                                      f"of range; allowed [0.0, {top}] (constraint.multiplier_max)")
        try:
            load_iteration = self.alg.load(loaded, load_cfg, strict)
        except (RuntimeError, ValueError, KeyError) as e:
            raise CheckpointError(f"checkpoint {os.fspath(path)!r}: {type(e).__name__}: {e}") from e
        if load_iteration:
            self.current_learning_iteration = int(loaded["iter"])
            if hasattr(self.alg, "updates_done"):     # PPOAux's imitation weight decays with the updates done
                self.alg.updates_done = self.current_learning_iteration + 1
        if multiplier is not None:
            try:
                constraint.load_state(multiplier)
            except (TypeError, ValueError) as e:
                raise CheckpointError(f"checkpoint {os.fspath(path)!r}: {e}") from e
        return loaded.get("infos")
