"""Multi-GPU training through torchrun and rsl-rl's own distributed mode (torch.distributed, NCCL).

    torchrun --nproc_per_node G train/run.py --distributed --num_envs 4096 ...

Each rank builds its own worlds on ``cuda:LOCAL_RANK``; rsl-rl's runner reads WORLD_SIZE / RANK / LOCAL_RANK,
all-reduces gradients and normaliser statistics, and only rank 0 logs and writes checkpoints.
This module only decides what differs between ranks: device, seeds and the hallway set.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from warpcrowd.config import ConfigError


@dataclass(frozen=True)
class RankPlan:
    rank: int            # global rank
    local_rank: int      # rank on this host (its GPU)
    world_size: int
    device: str
    seed: int            # world / crowd / noise / torch seed of this rank
    layout_seed: int     # hallway set of this rank (disjoint sets across ranks)
    is_main: bool        # rank 0: logs and checkpoints


def plan_rank(seed: int, layout_seed: int, device: str | None, environ=None) -> RankPlan:
    """The rank's share of a run from torchrun's environment (WORLD_SIZE, RANK, LOCAL_RANK).

    Seeds are offset by a large prime stride per rank so that no two ranks draw the same crowds, and each rank
    generates its own hallway set (``layout_seed + rank``), so G GPUs train on G times as many hallways.
    """
    env = os.environ if environ is None else environ
    try:
        world = int(env.get("WORLD_SIZE", "1"))
        rank = int(env.get("RANK", "0"))
        local = int(env.get("LOCAL_RANK", str(rank)))
    except ValueError as e:
        raise ConfigError(f"torchrun environment is malformed: {e}") from e
    if world < 1 or not (0 <= rank < world) or local < 0:
        raise ConfigError(f"torchrun environment out of range: WORLD_SIZE={world}, RANK={rank}, LOCAL_RANK={local}")
    if world > 1 or (device or "").startswith("cuda"):
        dev = f"cuda:{local}"
    else:
        dev = device or "cpu"
    return RankPlan(rank=rank, local_rank=local, world_size=world, device=dev,
                    seed=(seed + 7919 * rank) % (2**31 - 1), layout_seed=(layout_seed + rank) % (2**31 - 1),
                    is_main=rank == 0)
