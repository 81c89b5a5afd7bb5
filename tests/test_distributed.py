"""Multi-GPU plumbing on the CPU: per-rank seeds, devices and hallway sets; the torchrun launcher, 1 process."""

import os
import shutil
import subprocess
import sys

import pytest

from warpcrowd.config import ConfigError
from warpcrowd.distributed import plan_rank

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_ranks_get_distinct_seeds_hallways_and_their_own_gpu():
    plans = [plan_rank(5, 0, None, {"WORLD_SIZE": "4", "RANK": str(r), "LOCAL_RANK": str(r)}) for r in range(4)]
    assert [p.device for p in plans] == ["cuda:0", "cuda:1", "cuda:2", "cuda:3"]
    assert len({p.seed for p in plans}) == 4 and len({p.layout_seed for p in plans}) == 4
    assert [p.is_main for p in plans] == [True, False, False, False]
    assert plans[0].seed == 5 and plans[0].layout_seed == 0          # rank 0 = the single-GPU run
    two_hosts = plan_rank(5, 0, None, {"WORLD_SIZE": "8", "RANK": "6", "LOCAL_RANK": "2"})
    assert two_hosts.device == "cuda:2" and two_hosts.seed == plan_rank(5, 0, None, {"WORLD_SIZE": "8", "RANK": "6", "LOCAL_RANK": "0"}).seed


def test_single_process_keeps_the_requested_device():
    assert plan_rank(0, 0, "cpu", {}).device == "cpu"
    assert plan_rank(0, 0, None, {"WORLD_SIZE": "1", "RANK": "0"}).device == "cpu"


def test_bad_torchrun_environment_is_refused():
    with pytest.raises(ConfigError, match="RANK"):
        plan_rank(0, 0, None, {"WORLD_SIZE": "2", "RANK": "2"})
    with pytest.raises(ConfigError, match="malformed"):
        plan_rank(0, 0, None, {"WORLD_SIZE": "two"})


@pytest.mark.skipif(shutil.which("torchrun") is None and not os.path.exists(os.path.join(os.path.dirname(sys.executable), "torchrun")),
                    reason="torchrun not on PATH")
def test_torchrun_launcher_one_process(tmp_path):
    torchrun = shutil.which("torchrun") or os.path.join(os.path.dirname(sys.executable), "torchrun")
    cmd = [torchrun, "--standalone", "--nproc_per_node", "1", os.path.join(ROOT, "train", "run.py"), "--distributed",
           "--device", "cpu", "--num_envs", "2", "--max_pedestrians", "4", "--num_layouts", "3",
           "--num_steps_per_env", "4", "--max_iterations", "1", "--no_export", "--log_dir", str(tmp_path / "run")]
    r = subprocess.run(cmd, cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert (tmp_path / "run" / "model_0.pt").exists()
