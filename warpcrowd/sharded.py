"""The task split over worker processes: one Warp CPU thread per core (``--cpu_workers``).

Warp runs CPU kernels on one thread, so a single ``WarpCrowdEnv`` on the CPU uses one core however many the
machine has (measured: two Python threads stepping two environments gain ~1.2x, the launches hold the GIL).
:class:`ShardedEnv` runs ``num_workers`` ordinary ``WarpCrowdEnv`` instances, each with a contiguous share of
the worlds, in spawned processes, and presents them as one rsl-rl ``VecEnv``: the actions, observations,
rewards and done flags travel through shared-memory tensors (no copies through pipes), and a pipe only carries
the "step" message and each worker's log dict. The kernels are the same code as on the GPU; only the batch is
cut. A shared-memory VecEnv is what gymnasium's ``AsyncVectorEnv`` does; it is written out here because that
one expects gymnasium spaces and numpy, and rsl-rl wants torch TensorDicts.

Shard ``k`` runs with ``seed + k``: its worlds draw other crowds than the same world indices of one process
would (per-world streams are keyed by seed and world index), so a sharded run is not bitwise the same as an
unsharded one with the same seed; each shard on its own is deterministic.

Success looks like: ``ShardedEnv(cfg, 2).step(a)`` returns the same observation groups and shapes as
``WarpCrowdEnv(cfg).step(a)`` (tests/test_sharded.py: equal to its shards run as plain environments), and up
to ``num_workers`` times the control steps per second on idle cores (measured so far only on a contended
2-core VM, where the second core was a third to a half stolen: 0.86-1.24x, benchmarks/NOTES.md).
"""

from __future__ import annotations

import copy

import torch
import torch.multiprocessing as mp
from tensordict import TensorDict

from rsl_rl.env import VecEnv
from warpcrowd.config import ConfigError, WarpCrowdConfig


def shard_sizes(num_envs: int, num_workers: int) -> list[int]:
    """Worlds per worker, as equal as possible, the larger shares first (e.g. 10 over 3 -> [4, 3, 3])."""
    base, extra = divmod(num_envs, num_workers)
    return [base + (1 if k < extra else 0) for k in range(num_workers)]


def _worker(conn, cfg: WarpCrowdConfig, render_depth: bool) -> None:
    torch.set_num_threads(1)                          # one core per worker: torch must not compete for it
    from warpcrowd.task import WarpCrowdEnv

    try:
        env = WarpCrowdEnv(cfg, render_depth=render_depth)
    except Exception as e:  # noqa: BLE001 - report the worker's failure to the parent instead of hanging it
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    obs = env.get_observations()
    conn.send(("spec", {k: (tuple(v.shape[1:]), v.dtype) for k, v in obs.items()}, env.max_episode_length))
    buf = conn.recv()                                 # this worker's slices of the shared tensors
    for k, v in obs.items():
        buf["obs"][k].copy_(v)
    conn.send("ready")
    while True:
        msg = conn.recv()
        if msg == "close":
            return
        if msg == "health":
            conn.send(env.health_counters())
            continue
        obs, rew, dones, extras = env.step(buf["actions"])
        for k, v in obs.items():
            buf["obs"][k].copy_(v)
        buf["rewards"].copy_(rew)
        buf["dones"].copy_(dones)
        buf["time_outs"].copy_(extras["time_outs"])
        buf["episode_length"].copy_(env.episode_length_buf)
        conn.send({k: float(v) for k, v in extras.get("log", {}).items()})


class ShardedEnv(VecEnv):
    """``cfg.num_envs`` worlds of the task over ``num_workers`` CPU processes (see the module docstring)."""

    def __init__(self, cfg: WarpCrowdConfig, num_workers: int, render_depth: bool = True):
        cfg.validate()
        if cfg.device != "cpu":
            raise ConfigError(f"cpu_workers={num_workers} needs device='cpu' (got {cfg.device!r}): on a GPU one "
                              "process already runs every world in parallel")
        if not 1 <= num_workers <= cfg.num_envs:
            raise ConfigError(f"cpu_workers={num_workers} is out of range; allowed 1 to num_envs={cfg.num_envs}")
        if cfg.constraint.enabled and num_workers > 1:
            raise ConfigError(f"constraint.multiplier_lr={cfg.constraint.multiplier_lr} needs cpu_workers=1 (got "
                              f"{num_workers}): the Lagrange multiplier is one value over all worlds")
        self.cfg, self.device, self.num_envs, self.num_actions = cfg, "cpu", cfg.num_envs, 3
        self.step_dt = 1.0 / cfg.physics.control_hz
        self.sizes = shard_sizes(cfg.num_envs, num_workers)
        ctx = mp.get_context("spawn")                 # a fork would copy Warp's and torch's runtime state
        self._conns, self._procs = [], []
        for k, n in enumerate(self.sizes):
            sub = copy.deepcopy(cfg)
            sub.num_envs, sub.seed = n, cfg.seed + k
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, sub, render_depth), daemon=True)
            proc.start()
            self._conns.append(parent)
            self._procs.append(proc)
        replies = [c.recv() for c in self._conns]
        errors = [r[1] for r in replies if r[0] == "error"]
        if errors:
            self.close()
            raise RuntimeError(f"a worker failed to build its worlds: {errors[0]}")
        spec, self.max_episode_length = replies[0][1], replies[0][2]
        N = self.num_envs
        shared = lambda shape, dtype: torch.zeros((N, *shape), dtype=dtype).share_memory_()  # noqa: E731
        self._obs_buf = {k: shared(shape, dtype) for k, (shape, dtype) in spec.items()}
        self._actions = shared((3,), torch.float32)
        self._rewards, self._time_outs = shared((), torch.float32), shared((), torch.bool)
        self._dones, self._episode_length = shared((), torch.long), shared((), torch.long)
        lo = 0
        for conn, n in zip(self._conns, self.sizes):
            cut = slice(lo, lo + n)
            conn.send({"obs": {k: v[cut] for k, v in self._obs_buf.items()}, "actions": self._actions[cut],
                       "rewards": self._rewards[cut], "dones": self._dones[cut],
                       "time_outs": self._time_outs[cut], "episode_length": self._episode_length[cut]})
            lo += n
        for conn in self._conns:
            conn.recv()
        self._obs = self._fresh_obs()

    def _fresh_obs(self) -> TensorDict:
        return TensorDict({k: v.clone() for k, v in self._obs_buf.items()}, batch_size=[self.num_envs])

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self._episode_length.clone()

    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor):
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.num_actions}), got {tuple(actions.shape)}")
        self._actions.copy_(actions.detach().to("cpu", torch.float32))
        logs = self._ask_all("step")
        # a worker's episode and reward logs are means over its own worlds: weight them by its share of the
        # worlds; the Health/ counters are counts: add them
        log = {}
        for k in set().union(*logs):
            vals = [lg.get(k, 0.0) for lg in logs]
            total = sum(vals) if k.startswith("Health/") else sum(n * v for n, v in zip(self.sizes, vals)) / self.num_envs
            log[k] = torch.tensor(total)
        self._obs = self._fresh_obs()
        return self._obs, self._rewards.clone(), self._dones.clone(), {"time_outs": self._time_outs.clone(),
                                                                       "log": log}

    def _ask_all(self, msg: str) -> list:
        """Send ``msg`` to every worker and collect the replies; a dead worker is an error that names it."""
        try:
            for conn in self._conns:
                conn.send(msg)
            return [conn.recv() for conn in self._conns]
        except (EOFError, BrokenPipeError, ConnectionResetError) as e:
            dead = [(k, p.exitcode) for k, p in enumerate(self._procs) if not p.is_alive()]
            self.close()
            raise RuntimeError(f"a CPU worker process stopped (worker, exit code: {dead}); its worlds are lost, "
                               "restart the run (from its last checkpoint)") from e

    def health_counters(self) -> dict:
        """The workers' blow-up, non-finite-action and clamped-spawn counters, added up."""
        out = {}
        for counters in self._ask_all("health"):
            for k, v in counters.items():
                out[k] = out.get(k, 0) + v
        return out

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send("close")
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []

    def __del__(self):
        if getattr(self, "_procs", None):
            self.close()
