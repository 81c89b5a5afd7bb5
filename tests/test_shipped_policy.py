"""The policies shipped in checkpoints/ load safely on the CPU, act, their exports agree with them, and their
CPU evaluations reproduce the committed tables (first wave of trials)."""

import json
import os

import numpy as np
import pytest
import torch

from warpcrowd.config import CrowdConfig, SceneConfig, WarpCrowdConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(ROOT, "checkpoints", "h200_5m_paper")        # the paper's recipe, the reference
LOOK_TIED = os.path.join(ROOT, "checkpoints", "h200_5m_look_tied")  # the best: the camera tied to the motion


@pytest.mark.parametrize("folder, iteration", [(SHIPPED, 49), (LOOK_TIED, 50)])
def test_shipped_checkpoint_loads_weights_only_and_runs_on_cpu(folder, iteration):
    from warpcrowd.checkpoint import load_checkpoint
    from warpcrowd.evaluation import load_policy
    from warpcrowd.policy import onnx_actions
    from warpcrowd.task import WarpCrowdEnv

    ck = os.path.join(folder, f"model_{iteration}.pt")
    state = load_checkpoint(ck)                        # weights_only=True; trained on CUDA, mapped to CPU
    assert state["iter"] == iteration
    env = WarpCrowdEnv(WarpCrowdConfig(num_envs=2, device="cpu", scene=SceneConfig(num_layouts=2),
                                       crowd=CrowdConfig(max_pedestrians=6)))
    policy = load_policy(ck, env)
    obs = env.get_observations()
    for _ in range(3):
        a = policy(obs)
        assert a.shape == (2, 3) and torch.isfinite(a).all()
        obs, _, _, _ = env.step(a)
    one = obs[0:1]
    onnx = onnx_actions(os.path.join(folder, "policy.onnx"), one)
    np.testing.assert_allclose(onnx, policy(one).numpy(), atol=1e-4)
    jit = load_policy(os.path.join(folder, "policy.pt"), env)
    np.testing.assert_allclose(jit(one).numpy(), policy(one).numpy(), atol=1e-4)


# The README's first table was made on an Intel Xeon VM (re-run on 2026-12-24 on an AMD VM with the noise fix,
# benchmarks/results/eval/fixes_1224/; its first wave is unchanged); the same command on another kind of CPU gives another
# last bit in torch's convolutions (its vector kernels differ by CPU) and the crowd grows that into other
# outcomes (README, "What is deterministic"). Each file here is the same command's first wave on one CPU.
REFERENCE = "benchmarks/results/eval/policy_h200_5m_cpu360.json"          # the README's first table
SAME_COMMAND_OTHER_CPUS = ("benchmarks/results/eval/policy_h200_5m_amd_cpu360.json",          # AVX2, no numerics
                           "benchmarks/results/eval/policy_h200_5m_amd_avx512_cpu360.json",   # family 26
                           "benchmarks/results/eval/policy_h200_5m_amd_fam25_cpu360.json",    # family 25
                           "benchmarks/results/eval/policy_h200_5m_amd_fam25m1_cpu360.json",  # family 25 model 1, AVX2
                           "benchmarks/results/eval/policy_h200_5m_amd_fam23m1_cpu360.json")  # family 23 model 1, AVX2
IDENTITY = ("layout", "episode", "rng_key", "num_pedestrians")           # the trial's draw, not its rollout


def _first_wave(path):
    with open(os.path.join(ROOT, path)) as f:
        d = json.load(f)
    return d["meta"], d["trials"][:45]


def _made_on_this_kind_of_cpu(meta, here):
    """Bit for bit is promised only where the file records the same CPU (vendor, family, model), torch kernels
    and thread count. The model name is not enough: on an "AMD EPYC" VM with AVX-512 (family 26) trial 1 made
    another contact count than in policy_h200_5m_amd_cpu360.json, from an "AMD EPYC" VM whose other files of
    those days record AVX2; that file records no numerics, and files that record none get the outcome check
    alone. (The family-25 and family-26 AVX-512 files agree in all 360 trials, and so do the AVX2 ones of family
    23 model 1, family 25 model 1 and the unrecorded AVX2 VM, for both shipped policies, at 1 and at 2 torch
    threads: the vector kernels look like what counts, but the key stays the CPU until an Intel file records its
    numerics.)"""
    rec = meta.get("numerics") or {}
    keys = ("cpu_id", "torch_cpu_capability", "torch_num_threads")
    return meta["card"] == here["cpu"] and all(k in rec and rec[k] == here[k] for k in keys)


def _first_wave_here(tmp_path, method_args):
    """The first wave (45 trials at --num_envs 45) of the reference command, run here on the CPU: its JSON."""
    import subprocess
    import sys

    out = tmp_path / "e45.json"
    subprocess.run([sys.executable, "train/eval.py", *method_args, "--trials", "45", "--num_envs", "45",
                    "--device", "cpu", "--no_progress", "--out", str(out)], cwd=ROOT, check=True,
                   capture_output=True, timeout=1800)
    return json.loads(out.read_text())


def _assert_same_draws(ours, committed):
    """The same trials: numbers, hallways, episodes, crowd keys and head counts."""
    assert [t["trial"] for t in ours] == [t["trial"] for t in committed]
    for a, b in zip(ours, committed):
        for k in IDENTITY:
            assert a[k] == b[k], (a["trial"], k, a[k], b[k])


def _assert_outcomes_agree(ours, committed):
    """Successes that differ in few trials and in no direction (any CPU)."""
    from warpcrowd.stats import mcnemar_exact_p

    ours_only = sum(a["success"] and not b["success"] for a, b in zip(ours, committed))
    ref_only = sum(b["success"] and not a["success"] for a, b in zip(ours, committed))
    assert ours_only + ref_only <= 12 and mcnemar_exact_p(ours_only, ref_only) >= 0.01, (ours_only, ref_only)


def _scored_as_now(b):
    """A committed record as the evaluation scores it since 2026-12-24: files made before called an arrival on a
    violating step a goal (with a time); the rollout is the same."""
    return {**b, "reached_goal": False, "time_to_goal_s": None} if b["violation"] else b


def _assert_same_trials(ours, committed):
    """The same draws and rollouts: outcomes equal, measurements within 1e-3."""
    _assert_same_draws(ours, committed)
    for a, b in zip(ours, map(_scored_as_now, committed)):
        for k in ("success", "reached_goal", "violation", "timeout", "contacts"):
            assert a[k] == b[k], (a["trial"], k, a[k], b[k])
        for k in ("time_to_goal_s", "peak_force_N", "impulse_Ns", "path_length_m"):
            if b[k] is None:
                assert a[k] is None, (a["trial"], k)
            else:
                assert abs(a[k] - b[k]) <= 1e-3 * max(1.0, abs(b[k])), (a["trial"], k, a[k], b[k])


def test_cpu_evaluation_reproduces_the_committed_table(tmp_path):
    """The first wave of the committed 360-trial evaluation, re-run on the CPU: bit for bit (1e-3) against
    the file made on this kind of CPU, if one is committed; and on any CPU, the same trials with outcomes
    that differ in few trials and in no direction against the README's table.
    Over 45 trials that outcome check tells the shipped policy from a robot or controller some 10 points
    better or worse (a softer bumper, the shield, the freeze baseline fail it against the committed files),
    not from one of like success (the other trained policies pass it)."""
    import warnings

    run = _first_wave_here(tmp_path, ["--checkpoint", os.path.join(SHIPPED, "model_49.pt")])
    ours, here = run["trials"], run["meta"]["numerics"]    # what the evaluation itself ran on (its threads)

    refs = {p: _first_wave(p) for p in (REFERENCE, *SAME_COMMAND_OTHER_CPUS)}
    committed = refs[REFERENCE][1]
    _assert_same_draws(ours, committed)
    # measured against the Intel file: 2 + 2 of 45 on an AVX2 AMD EPYC (7 with torch held to its scalar kernels),
    # 4 + 3 on an AVX-512 one
    _assert_outcomes_agree(ours, committed)

    same_cpu = [trials for meta, trials in refs.values() if _made_on_this_kind_of_cpu(meta, here)]
    if not same_cpu:
        warnings.warn(f"no committed evaluation was made on {here['cpu_id']} ({here['torch_cpu_capability']}, "
                      f"{here['torch_num_threads']} threads): "
                      "only the outcome check ran")
        return
    _assert_same_trials(ours, same_cpu[0])


LOOK_TIED_REFERENCE = "benchmarks/results/eval/h200_queue/look_tied_seed0_amd_fam25_cpu360.json"   # AVX-512, model 17
LOOK_TIED_SAME_COMMAND_OTHER_CPUS = ("benchmarks/results/eval/h100_queue/look_tied_seed0_amd_fam25m1_cpu360.json",  # AVX2
                                     "benchmarks/results/eval/h200_queue/look_tied_seed0_amd_fam23m1_cpu360.json")  # AVX2


def test_look_tied_policy_reproduces_its_committed_table(tmp_path):
    """The camera-tied policy: its first wave repeats the committed file made on this kind of CPU bit for bit
    (AMD family 25 model 17 with AVX-512, family 25 or 23 model 1 with AVX2), and on any CPU the same draws with outcomes that
    differ in few trials and in no direction from the reference file. Its export records the tie, so eval.py of policy.pt evaluates the same robot as of the
    checkpoint (the third action ignored, the camera following the motion)."""
    import warnings

    from warpcrowd.trained import checkpoint_cfg

    from_ckpt = checkpoint_cfg(os.path.join(LOOK_TIED, "model_50.pt"))
    from_export = checkpoint_cfg(os.path.join(LOOK_TIED, "policy.pt"))
    assert from_ckpt.robot.heading_follows_motion and from_export.to_dict() == from_ckpt.to_dict()

    run = _first_wave_here(tmp_path, ["--checkpoint", os.path.join(LOOK_TIED, "model_50.pt")])
    ours, here = run["trials"], run["meta"]["numerics"]
    refs = {p: _first_wave(p) for p in (LOOK_TIED_REFERENCE, *LOOK_TIED_SAME_COMMAND_OTHER_CPUS)}
    committed = refs[LOOK_TIED_REFERENCE][1]
    assert run["meta"]["config"]["robot"]["heading_follows_motion"] is True
    _assert_same_draws(ours, committed)
    _assert_outcomes_agree(ours, committed)
    same_cpu = [trials for meta, trials in refs.values() if _made_on_this_kind_of_cpu(meta, here)]
    if not same_cpu:
        warnings.warn(f"no look-tied table was made on {here['cpu_id']} ({here['torch_cpu_capability']}): "
                      "only the outcome check ran")
        return
    _assert_same_trials(ours, same_cpu[0])


def test_path_follower_reproduces_its_committed_table_on_any_cpu(tmp_path):
    """Without a network the whole rollout (crowd, contacts, robot, metrics) is the same on any CPU: the
    path follower's first wave repeats its committed file (made on an Intel Xeon VM; repeated on an AMD
    EPYC) bit for bit. A change to the physics, the crowd or the trial draw fails this."""
    ours = _first_wave_here(tmp_path, ["--baseline", "follow"])["trials"]
    _assert_same_trials(ours, _first_wave("benchmarks/results/eval/baseline_follow_cpu360.json")[1])
