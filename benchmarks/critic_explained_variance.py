"""How well a trained critic predicts the return it was trained on, on fresh rollouts of its own actor.

    python benchmarks/critic_explained_variance.py --checkpoint A/model_50.pt --checkpoint B/model_50.pt \
        --num_envs 32 --steps 600 --out benchmarks/results/critic_explained_variance_cpu.json

Each checkpoint's actor drives its training config's crowd and hallways (``warpcrowd.trained.checkpoint_cfg``:
the same robot, crowd and rewards, with ``--num_envs`` worlds on ``--device``), sampling its actions as in training.
Every step records the critic's value V(s_t), the reward and the episode ends. The return is what rsl-rl's PPO
targets with lambda = 1: R_t = r_t + gamma (1 - done_t) R_{t+1}, where a time-out adds gamma V(s_{t+1}) to its
reward as rsl-rl does, and the last step bootstraps from V(s_T). The first ``--steps - --tail`` steps are scored, so
the bootstrap at the end weighs at most gamma^tail. Reported: the explained variance 1 - Var(R - V) / Var(R) over
every (world, step) scored and the mean squared error, with a 95 % bootstrap interval over the worlds (each world's
rollout is resampled whole, so the steps within it stay together).

A critic that reads the ``attention`` group (``train.critic_sees_attention``) is scored twice on the same rollout:
as it is, and with the group set to zero (every nearby person taken for one who gives way). The gap is what the
critic takes from knowing who ignores the robot, measured on its own trajectories, with no second run involved.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def explained_variance(returns, values) -> float:
    """1 - Var(R - V) / Var(R) (1: the value predicts every return; 0: no better than their mean)."""
    import torch

    return float(1.0 - torch.var(returns - values) / torch.var(returns).clamp(min=1e-12))


def world_bootstrap_ci(returns, values, values_other=None, n_boot: int = 2000, seed: int = 0):
    """95 % percentile intervals of the explained variance (and, given ``values_other``, of its difference from
    the one with ``values_other``) over ``n_boot`` resamplings of the worlds: returns and values are (T, N)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    n = returns.shape[1]
    ev, diff = [], []
    for _ in range(n_boot):
        idx = torch.randint(0, n, (n,), generator=g)
        r, v = returns[:, idx].reshape(-1), values[:, idx].reshape(-1)
        ev.append(explained_variance(r, v))
        if values_other is not None:
            diff.append(ev[-1] - explained_variance(r, values_other[:, idx].reshape(-1)))
    q = lambda xs: [float(x) for x in torch.quantile(torch.tensor(xs), torch.tensor([0.025, 0.975]))]  # noqa: E731
    return q(ev), (q(diff) if diff else None)


def discounted_returns(rewards, dones, time_outs, next_values, last_value, gamma: float):
    """(T, N) returns R_t = r_t + gamma * V(s_{t+1}) * time_out_t + gamma * (1 - done_t) * R_{t+1}, R_T = V(s_T)."""
    import torch

    out = torch.empty_like(rewards)
    ret = last_value
    for t in range(rewards.shape[0] - 1, -1, -1):
        r = rewards[t] + gamma * next_values[t] * time_outs[t]
        ret = r + gamma * (1.0 - dones[t]) * ret
        out[t] = ret
    return out


def score(path: str, args) -> dict:
    import torch

    from warpcrowd.checkpoint import WarpCrowdRunner
    from warpcrowd.policy import make_runner_cfg
    from warpcrowd.task import WarpCrowdEnv
    from warpcrowd.trained import rollout_cfg

    cfg = rollout_cfg(path, args.num_envs, args.device, args.seed)
    if args.max_pedestrians is not None:
        cfg.crowd.max_pedestrians = args.max_pedestrians
    cfg.validate()
    torch.manual_seed(args.seed)
    env = WarpCrowdEnv(cfg)
    runner = WarpCrowdRunner(env, make_runner_cfg(cfg.train), log_dir=None, device=env.device)
    runner.load(path)
    actor, critic = runner.alg.actor.eval(), runner.alg.critic.eval()
    reads_attention = "attention" in critic.obs_groups
    gamma = float(cfg.train.gamma)
    values, values_blind, rewards, dones, time_outs = [], [], [], [], []
    obs = env.get_observations()
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(args.steps):
            values.append(critic(obs).squeeze(-1))
            if reads_attention:
                blind = obs.clone()
                blind["attention"] = torch.zeros_like(blind["attention"])
                values_blind.append(critic(blind).squeeze(-1))
            obs, rew, done, extras = env.step(actor(obs, stochastic_output=True))
            rewards.append(rew.float())
            dones.append(done.float())
            time_outs.append(extras["time_outs"].float())
        last = critic(obs).squeeze(-1)
    wall = time.perf_counter() - t0
    values, rewards, dones, time_outs = (torch.stack(xs) for xs in (values, rewards, dones, time_outs))  # (T, N)
    next_values = torch.cat([values[1:], last[None]]) * time_outs     # V(s_{t+1}), where a time-out needs it
    R = discounted_returns(rewards, dones, time_outs, next_values, last, gamma)
    k = args.steps - args.tail
    R2, V2 = R[:k], values[:k]
    Vb2 = torch.stack(values_blind)[:k] if reads_attention else None
    ci, ci_gap = world_bootstrap_ci(R2, V2, Vb2, seed=args.seed)
    R, V = R2.reshape(-1), V2.reshape(-1)
    out = {"checkpoint": path, "reads_attention": reads_attention, "gamma": gamma, "scored": int(R.numel()),
           "episodes_ended": int(dones[:k].sum()), "rollout_wall_s": round(wall, 1),
           "return_mean": float(R.mean()), "return_std": float(R.std()),
           "explained_variance": explained_variance(R, V), "explained_variance_ci95_worlds": ci,
           "mse": float(((R - V) ** 2).mean())}
    if reads_attention:
        Vb = Vb2.reshape(-1)
        out["explained_variance_attention_zeroed"] = explained_variance(R, Vb)
        out["attention_gain_ci95_worlds"] = ci_gap          # EV as it is minus EV with the group zeroed
        out["mse_attention_zeroed"] = float(((R - Vb) ** 2).mean())
    out["health"] = env.health_counters()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", action="append", required=True, help="a model_N.pt (repeatable)")
    ap.add_argument("--num_envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=600, help="control steps rolled out per checkpoint")
    ap.add_argument("--tail", type=int, default=300, help="last steps only bootstrapped into, not scored")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--max_pedestrians", type=int, default=None, help="override the training config's slots")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if not 0 < args.tail < args.steps:
        raise SystemExit(f"error: --tail={args.tail} must lie in (0, --steps={args.steps})")
    rows = [score(p, args) for p in args.checkpoint]
    for r in rows:
        extra = (f"; attention zeroed: {r['explained_variance_attention_zeroed']:.3f} "
                 f"(mse {r['mse_attention_zeroed']:.2f}; the gain's 95 % interval over worlds "
                 f"[{r['attention_gain_ci95_worlds'][0]:.3f}, {r['attention_gain_ci95_worlds'][1]:.3f}])"
                 if r["reads_attention"] else "")
        lo, hi = r["explained_variance_ci95_worlds"]
        print(f"{r['checkpoint']}: explained variance {r['explained_variance']:.3f} [{lo:.3f}, {hi:.3f}] "
              f"(mse {r['mse']:.2f}, "
              f"return {r['return_mean']:.2f} +- {r['return_std']:.2f}, {r['scored']} steps scored, "
              f"{r['episodes_ended']} episodes ended){extra}")
    if args.out:
        from warpcrowd.device import code_state, machine_info, numerics_info

        commit, dirty = code_state()
        card, driver = machine_info(args.device)
        meta = {"benchmark": "critic_explained_variance", "card": card, "driver": driver, "git_commit": commit,
                "git_dirty": dirty, **({"numerics": numerics_info()} if args.device == "cpu" else {}),
                "command": "python benchmarks/critic_explained_variance.py " + shlex.join(sys.argv[1:] if argv is None else argv),
                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
        json.dump({"meta": meta, "runs": rows}, open(args.out, "w"), indent=1)
    return rows


if __name__ == "__main__":
    main()
