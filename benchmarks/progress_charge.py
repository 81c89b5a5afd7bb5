"""How much the old progress reward charged a trained policy for standing behind its furthest point.

Until db712c9 the progress term paid ``s - max(s so far)`` (s: arc length along the path [m]) instead of the
step's gain ``s - s_previous``. This runs a policy in its training conditions (the training hallways, a density)
and scores every step both ways from the same rollout: the step's gain (the ``progress`` term on its own) is read
where the task computes it (``rewards.compute``), and the old term is rebuilt from it and the task's own
``behind_furthest_m`` (how far the robot was behind its furthest point at the step's start): old = clamp(gain -
behind, -1, 1), which the default ``reward.behind_furthest = -progress`` pays (tests/test_task.py). Reported per
finished episode: the net progress (the gains' sum), the old terms' sum, the charge (old - new, <= 0), the share
of steps spent behind the furthest point, and the charge at the config's progress scale in units of the violation
penalty.

Success looks like: a JSON with the episode count and the numbers above; ``charge_per_episode`` 0 would mean the
bug never touched this policy's rollouts.

    python benchmarks/progress_charge.py --checkpoint checkpoints/h200_5m_look_tied --num_envs 16 --steps 300 \\
        --json benchmarks/results/progress_charge_look_tied_cpu.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpcrowd import rewards  # noqa: E402
from warpcrowd.cli import StrictParser  # noqa: E402
from warpcrowd.device import code_digest, code_state, machine_info  # noqa: E402
from warpcrowd.evaluation import load_policy  # noqa: E402
from warpcrowd.trained import checkpoint_cfg, resolve_checkpoints  # noqa: E402


def main(argv=None):
    ap = StrictParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="model_N.pt or a checkpoint folder")
    ap.add_argument("--num_envs", type=int, default=16)
    ap.add_argument("--steps", type=int, default=300, help="control steps to run (0.1 s each)")
    ap.add_argument("--density", type=float, default=1.0, help="persons/m^2 (the recipe's training density)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", help="write the result here")
    args = ap.parse_args(argv)
    if args.num_envs < 1 or args.steps < 1:
        ap.error(f"--num_envs and --steps must be >= 1, got {args.num_envs} and {args.steps}")
    from warpcrowd.task import WarpCrowdEnv

    git_commit, git_dirty = code_state()
    ckpt = resolve_checkpoints([args.checkpoint])[0]
    cfg = checkpoint_cfg(ckpt)
    cfg.num_envs, cfg.device, cfg.seed = args.num_envs, args.device, args.seed
    cfg.crowd.density_ppm2, cfg.crowd.density_range_ppm2 = args.density, None
    cfg.validate()
    env = WarpCrowdEnv(cfg)
    policy = load_policy(ckpt, env)

    seen = {}
    compute = rewards.compute

    def spy(reward_cfg, ctx):                  # the step's gain and deficit, where the task computes them
        seen["delta"], seen["behind"] = ctx.progress_delta_m.clone(), ctx.behind_furthest_m.clone()
        return compute(reward_cfg, ctx)
    rewards.compute = spy

    N = args.num_envs
    new_sum, old_sum, behind, steps = (torch.zeros(N) for _ in range(4))
    done_eps = {"new": [], "old": [], "behind": [], "steps": []}
    obs = env.get_observations()
    with torch.no_grad():
        for _ in range(args.steps):
            obs, _, dones, _ = env.step(policy(obs))
            d = seen["delta"].cpu()
            old = (d - seen["behind"].cpu()).clamp(-1.0, 1.0)
            new_sum += d
            old_sum += old
            behind += (old < 0).float()
            steps += 1
            for w in torch.nonzero(dones.cpu()).flatten().tolist():
                for k, v in (("new", new_sum), ("old", old_sum), ("behind", behind), ("steps", steps)):
                    done_eps[k].append(float(v[w]))
                for v in (new_sum, old_sum, behind, steps):
                    v[w] = 0.0
    rewards.compute = compute
    n = len(done_eps["new"])
    if n == 0:
        raise SystemExit("no episode finished: run more --steps")
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    charge = [o - w for o, w in zip(done_eps["old"], done_eps["new"])]
    scale, viol = cfg.reward.progress, cfg.reward.violation
    out = {
        "meta": {"command": "python benchmarks/progress_charge.py " + " ".join(sys.argv[1:] if argv is None else argv),
                 "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                 "card": machine_info(args.device)[0], "device": args.device, "git_commit": git_commit,
                 "git_code_modified": git_dirty, "code_sha256": code_digest(),
                 "checkpoint": os.path.relpath(ckpt), "density_ppm2": args.density, "num_envs": N,
                 "steps": args.steps, "seed": args.seed, "reward_progress_scale": scale,
                 "reward_violation": viol},
        "episodes": n,
        "net_progress_m_per_episode": mean(done_eps["new"]),
        "old_term_m_per_episode": mean(done_eps["old"]),
        "charge_m_per_episode": mean(charge),
        "episodes_charged_share": sum(c < -1e-6 for c in charge) / n,
        "charge_worst_episode_m": min(charge),
        "share_of_steps_behind_furthest_point": sum(done_eps["behind"]) / sum(done_eps["steps"]),
        "charge_per_episode_in_violation_penalties": mean(charge) * scale / abs(viol) if viol else None,
    }
    print(json.dumps({k: v for k, v in out.items() if k != "meta"}, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
