"""Helpers under benchmarks/ that produce committed results: checked against values written by hand."""

import importlib.util
import json
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "benchmarks", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tb_curves_merges_resumed_event_files_and_thins(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    run = tmp_path / "runA"
    # two calls of one resumed run write two event files into the same folder; iteration 3 appears in both
    for steps, offset in ((range(0, 4), 0.0), (range(3, 9), 100.0)):
        w = SummaryWriter(log_dir=str(run))
        for it in steps:
            w.add_scalar("Episode/success", offset + it, it)
            w.add_scalar("Not/kept", 1.0, it)
        w.close()
    tb = _load("tb_curves")
    out = tmp_path / "c.json"
    tb.main([str(run), "--every", "3", "--out", str(out), "--meta", '{"card": "test"}'])
    d = json.loads(out.read_text())
    assert d["card"] == "test"
    r = d["runs"]["runA"]
    assert r["iterations"] == [0, 8]
    # every 3rd iteration from the first, plus the last; the later file's value of iteration 3 wins
    assert r["curves"]["Episode/success"] == [[0, 0.0], [3, 103.0], [6, 106.0], [8, 108.0]]
    assert "Not/kept" not in r["curves"]
    with pytest.raises(SystemExit):
        tb.main([str(tmp_path / "empty"), "--out", str(out)])


def _variant_lines():
    import glob
    import re
    recipe = re.compile(r"^(?:#\s*)?([A-Za-z_]\w*)\s+(--\S.*)$")   # "name --flags", or "# name --flags" (not run)
    for path in sorted(glob.glob(os.path.join(ROOT, "benchmarks", "variants_*.txt"))):
        for line in open(path):
            m = recipe.match(line.strip())
            if m:
                yield pytest.param(m.group(2).split(), id=f"{os.path.basename(path)}:{m.group(1)}")


@pytest.mark.parametrize("flags", list(_variant_lines()))
def test_every_committed_training_recipe_parses_and_validates(flags):
    """A typo in a GPU recipe (a flag, a --set key or value, a checkpoint path) fails here, not on the lent card.
    The flags are split on whitespace, quotes kept, as benchmarks/gpu_train_variants.sh's unquoted $flags are."""
    import sys
    sys.path.insert(0, os.path.join(ROOT, "train"))
    import run as train_run

    from warpcrowd.cli import apply_overrides
    from warpcrowd.config import WarpCrowdConfig

    args = train_run.parse(flags)
    cfg = train_run.config_from_args(args)
    apply_overrides(cfg, args.set)
    assert isinstance(cfg, WarpCrowdConfig)
    if args.init_from is not None:
        assert os.path.isfile(os.path.join(ROOT, args.init_from)), args.init_from


def test_outcome_overlap_against_hand_counts():
    ov = _load("outcome_overlap")
    import numpy as np
    # 3 controllers x 4 trials of one bin: trial 0 all succeed, trial 3 all fail, trials 1-2 one each
    s = np.array([[1, 1, 0, 0], [1, 0, 1, 0], [1, 0, 0, 0]], dtype=bool)
    r = ov.overlap(s, np.array([">1.0"] * 4))[">1.0"]
    assert r["success"] == [0.5, 0.5, 0.25] and r["best"] == 0.5
    assert r["union"] == 0.75 and r["all_fail"] == 0.25
    fails = np.array([0, 2, 2, 3])                     # controllers failing each trial
    assert r["failing_controllers_var"] == pytest.approx(fails.var())
    assert r["failing_controllers_var_if_independent"] == pytest.approx(0.25 + 0.25 + 0.1875)
    p = [x for x in ov.pairs(s, np.array([">1.0"] * 4), ["a", "b", "c"]) if x["a"] == "a" and x["b"] == "b"][0]
    assert (p["a_or_b"], p["a_and_b"]) == (0.75, 0.25)


def test_learning_rollout_counts_blind_motion_and_the_side_kept():
    """benchmarks/learning.py's blind-motion rate: 0 driving straight at the camera's axis, most of the steps when
    told to drive 90 deg right of it (the velocity takes about 1 s at 1.5 m/s^2 to swing out of the view); and its
    median offset from the A* path."""
    import torch

    from warpcrowd.config import CrowdConfig, SceneConfig, TaskConfig, WarpCrowdConfig
    from warpcrowd.task import WarpCrowdEnv

    learning = _load("learning")
    env = WarpCrowdEnv(WarpCrowdConfig(num_envs=2, device="cpu", scene=SceneConfig(num_layouts=2),
                                       crowd=CrowdConfig(max_pedestrians=1, density_ppm2=0.0)))
    straight = learning.rollout(env, lambda o: torch.tensor([[1.0, 0.0, 0.0]] * 2), 10)
    sideways = learning.rollout(env, lambda o: torch.tensor([[1.0, -0.5, 0.0]] * 2), 25)
    assert straight["blind_motion_rate"] == 0.0
    assert sideways["blind_motion_rate"] > 0.6, sideways
    # the side of the A* path it keeps (left positive): the path follower on it reads 0, on a path moved 0.3 m to
    # the right-hand crowd's side -0.3 m (the evaluation's path_offset_m reads the same, tests/test_eval.py)
    from warpcrowd.baselines import make_baseline

    on_path = learning.rollout(env, make_baseline("follow", env), 40)
    lane = WarpCrowdEnv(WarpCrowdConfig(num_envs=2, device="cpu", scene=SceneConfig(num_layouts=2),
                                        crowd=CrowdConfig(max_pedestrians=1, density_ppm2=0.0),
                                        task=TaskConfig(lane_offset_m=0.3)))
    moved = learning.rollout(lane, make_baseline("follow", lane), 40)
    assert abs(on_path["astar_offset_median_m"]) < 0.05, on_path
    assert moved["astar_offset_median_m"] == pytest.approx(-0.3, abs=0.08), moved


def test_warp_log_filter_drops_module_loads_but_not_import_errors():
    import subprocess
    lines = ["Module kernels.crowd 1a2b3c4 load on device 'cuda:0' took 2.10 ms  (cached)",
             "Module __main__ 668b91a load on device 'cpu' took 4060.73 ms  (compiled)",
             "ModuleNotFoundError: No module named 'git'",
             "Module count: 3 (a log line that is not Warp's)"]
    out = subprocess.run(["bash", "-c", f". {os.path.join(ROOT, 'benchmarks', 'warp_log.sh')}; drop_module_loads"],
                         input="\n".join(lines) + "\n", capture_output=True, text=True, check=True).stdout
    assert out.splitlines() == lines[2:]


def test_gpu_train_script_shows_why_a_run_stopped(tmp_path):
    """benchmarks/gpu_train.sh keeps the error line of a failed run (it used to drop every line starting
    'Module', and with it "ModuleNotFoundError: No module named 'git'", the card's one missing package)."""
    import subprocess
    import sys
    fake = tmp_path / "site" / "rsl_rl"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("import warpcrowd_test_missing_module  # noqa: F401\n")
    env = dict(os.environ, PYTHONPATH=f"{tmp_path / 'site'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
               PATH=f"{os.path.dirname(sys.executable)}{os.pathsep}{os.environ['PATH']}",
               LOG=str(tmp_path / "log"))
    out = subprocess.run(["bash", os.path.join(ROOT, "benchmarks", "gpu_train.sh"), str(tmp_path / "out"), "120",
                          "--device", "cpu", "--num_envs", "2"], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert "ModuleNotFoundError: No module named 'warpcrowd_test_missing_module'" in out.stdout, out.stdout[-2000:]
    assert "wall_s=" in out.stdout


def test_policy_latency_times_an_ensemble_as_exported(tmp_path):
    """--ensemble 2: every runtime gives the eager mean of the two actors (the single file export.py ships),
    and the parameter count is twice one actor's."""
    pl = _load("policy_latency")
    one = pl.main(["--calls", "3", "--warmup", "1"])
    two = pl.main(["--calls", "3", "--warmup", "1", "--ensemble", "2", "--json", str(tmp_path / "e2.json")])
    assert two["ensemble_size"] == 2 and json.load(open(tmp_path / "e2.json"))["ensemble_size"] == 2
    assert two["parameters"]["exported"] == 2 * one["parameters"]["exported"]
    assert {r["runtime"] for r in two["results"]} == {"torch_eager", "torchscript", "onnxruntime"}
    assert max(r["max_abs_diff_vs_eager"] for r in two["results"]) < 1e-5
    with pytest.raises(SystemExit):
        pl.main(["--ensemble", "0"])


def test_side_vs_outcome_spearman_against_scipy_docs_and_hand_counts(tmp_path):
    sv = _load("side_vs_outcome")
    # scipy.stats.spearmanr's documented example: rho = 0.8207826816681233 (one tie in y)
    rho, p = sv.spearman([1, 2, 3, 4, 5], [5, 6, 7, 8, 7], permutations=20_000)
    assert rho == pytest.approx(0.8207826816681233, abs=1e-12)
    # four runs in perfect reverse order: |rho| = 1, and 2 of the 24 orders are as extreme, p = 1/12
    rho, p = sv.spearman([0.0, 0.1, 0.2, 0.3], [9, 7, 5, 1], permutations=20_000)
    assert rho == pytest.approx(-1.0) and p == pytest.approx(1 / 12, abs=0.01)

    def write(name, offsets, outcomes, empty):   # outcomes: (bin, success, violation_initiator or None)
        trials = [{"density": 1.0, "offset_to_traffic_side_m": o, "bin": b, "success": s,
                   "violation": who is not None, "violation_initiator": who}
                  for o, (b, s, who) in zip(offsets, outcomes)]
        trials.append({"density": 0.0, "offset_to_traffic_side_m": empty, "bin": "<1.0", "success": True,
                       "violation": False, "violation_initiator": None})     # an empty hallway: not in the median
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({"meta": {"method": name, "seed": 0}, "trials": trials}))
        return str(path)

    a = write("a", [0.0, 0.1, -0.1], [("<1.0", False, "person"), ("<1.0", True, None), (">1.0", False, "robot")], 5.0)
    b = write("b", [0.3, 0.2, 0.4], [("<1.0", True, None), ("<1.0", True, None), (">1.0", False, "person")], 6.0)
    c = write("c", [0.5, 0.6, 0.7], [("<1.0", True, None), ("=1.0", True, None), (">1.0", True, None)], -1.0)
    rep = sv.main(["--run", "a", a, "--run", "b", b, "--run", "c", c, "--permutations", "2000",
                   "--out", str(tmp_path / "out.json")])
    ra = rep["runs"]["a"]
    assert ra["offset_to_traffic_side_median_m"] == pytest.approx(0.0) and ra["trials"] == 4
    assert ra["person_started_per_100"] == pytest.approx(25.0) and ra["robot_started_per_100"] == pytest.approx(25.0)
    assert ra["success_<1.0"] == pytest.approx(2 / 3) and ra["success_=1.0"] is None
    assert rep["correlation_with_offset"]["success_<1.0"]["spearman_rho"] == pytest.approx(0.8660254, abs=1e-6)
    # the empty hallways' offsets 5 / 6 / -1 (ranks 2 3 1) against the crowd's 0.0 / 0.3 / 0.6 (1 2 3): rho = -0.5
    assert ra["offset_to_traffic_side_empty_median_m"] == pytest.approx(5.0)
    assert rep["empty_hallway_offset_correlation"]["spearman_rho"] == pytest.approx(-0.5)
    with pytest.raises(SystemExit):
        sv.main(["--run", "a", a, "--run", "b", b])       # two runs: no rank correlation

    # --curves: the training log's side by iteration, matched to the runs by name. At iteration 0 the logs rank
    # the runs in reverse (rho -1 with the evaluated sides 0.0 / 0.3 / 0.6), at 50 in order (+1); iteration 25,
    # logged by two runs only, has no correlation; run d, not evaluated, is left out
    tag = "Episode/offset_to_traffic_side_m"
    curves = {"runs": {"a": {"curves": {tag: [[0, 0.3], [25, 0.0], [50, -0.1]]}},
                       "b": {"curves": {tag: [[0, 0.2], [25, 0.1], [50, 0.1]]}},
                       "c": {"curves": {tag: [[0, 0.1], [50, 0.2]]}},
                       "d": {"curves": {tag: [[0, 9.0], [25, 9.0], [50, 9.0]]}},
                       "e": {"curves": {"Episode/success": [[0, 0.5]]}}}}
    cf = tmp_path / "curves.json"
    cf.write_text(json.dumps(curves))
    rep = sv.main(["--run", "a", a, "--run", "b", b, "--run", "c", c, "--curves", str(cf), "--permutations", "2000"])
    early = rep["training_side_correlation_by_iteration"]
    assert sorted(early) == [0, 50] and early[0]["runs"] == 3
    assert early[0]["offset_to_traffic_side_median_m"]["spearman_rho"] == pytest.approx(-1.0)
    assert early[50]["offset_to_traffic_side_median_m"]["spearman_rho"] == pytest.approx(1.0)
    assert early[50]["success_<1.0"]["spearman_rho"] == pytest.approx(0.8660254, abs=1e-6)   # b and c tie at 1.0
    assert rep["runs"]["c"]["training_side_m"] == {0: 0.1, 50: 0.2}
    with pytest.raises(SystemExit, match="in two curves files"):
        sv.main(["--run", "a", a, "--run", "b", b, "--run", "c", c, "--curves", str(cf), str(cf)])


@pytest.mark.parametrize("arg, message", [("benchmarks", "must be a folder under checkpoints/"),
                                          ("checkpoints/no_such_run", "does not exist in this checkout")])
def test_gpu_prepare_rejects_a_bad_checkpoint_dir_before_changing_anything(tmp_path, arg, message):
    """benchmarks/gpu_prepare.sh checks its CHECKPOINT_DIR arguments first: a bad one exits 2 naming it, before any
    download, stage generation or sparse checkout (run in a scratch repository holding only the script)."""
    import shutil
    import subprocess
    repo = tmp_path / "repo"
    (repo / "benchmarks").mkdir(parents=True)
    (repo / "checkpoints" / "kept_run").mkdir(parents=True)
    shutil.copy(os.path.join(ROOT, "benchmarks", "gpu_prepare.sh"), repo / "benchmarks")
    subprocess.run(["git", "init", "-q"], cwd=repo, check=True)
    exclude_before = (repo / ".git" / "info" / "exclude").read_text()
    out = subprocess.run(["bash", "benchmarks/gpu_prepare.sh", "checkpoints/kept_run", arg], cwd=repo,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stdout + out.stderr
    assert message in out.stderr and repr(arg).strip('"') in out.stderr
    assert (repo / ".git" / "info" / "exclude").read_text() == exclude_before
    assert not (repo / ".stages").exists() and not (repo / ".whl-c").exists()
    assert not (repo / ".git" / "info" / "sparse-checkout").exists()


def _trial(bin_, *, success, goal=None, time=None, timeout=False, initiator=None, hit=None, offset=None, cmd=None):
    goal = success if goal is None else goal
    return {"bin": bin_, "success": success, "reached_goal": goal, "time_to_goal_s": time if goal else None,
            "timeout": timeout, "violation": initiator is not None, "violation_initiator": initiator,
            "hit_person": hit, "offset_to_traffic_side_m": offset, "cmd_toward_after_seen_mps": cmd}


def test_results_table_pools_seeds_against_hand_counts(tmp_path, capsys):
    """--pool: one row per method over its trial-seed files, the RESULTS study columns counted by hand."""
    rt = _load("results_table")
    seed0 = [_trial("<1.0", success=True, time=4.0, offset=0.3), _trial("<1.0", success=False, timeout=True),
             _trial("=1.0", success=False, initiator="robot", hit="inattentive", offset=-0.1, cmd=0.8),
             _trial(">1.0", success=True, time=6.0, offset=0.5)]
    seed1 = [_trial("<1.0", success=True, time=5.0, offset=0.1),
             _trial("=1.0", success=True, time=7.0),
             _trial(">1.0", success=False, initiator="person", hit="standing", cmd=0.2),
             _trial(">1.0", success=False, initiator="person", hit="inattentive", cmd=0.5)]
    d = tmp_path / "yield"
    d.mkdir()
    for seed, trials in ((0, seed0), (1, seed1)):
        (d / f"pol_seed{seed}.json").write_text(json.dumps(
            {"meta": {"seed": seed, "method": "checkpoint:m.pt", "checkpoint_sha256": "ab"}, "trials": trials}))
    p = rt.pooled(seed0 + seed1)
    assert p["bins"]["<1.0"] == {"n": 3, "success": 2 / 3, "goal_rate": 2 / 3, "time_mean_s": 4.5,
                                 "timeout_rate": 1 / 3}
    assert p["bins"]["=1.0"]["success"] == 0.5 and p["bins"]["=1.0"]["time_mean_s"] == 7.0
    assert p["bins"][">1.0"]["success"] == 1 / 3
    assert (p["violations_robot"], p["violations_person"], p["violations_inattentive"]) == (1, 2, 2)
    assert p["offset_to_traffic_side_median_m"] == pytest.approx(0.2)    # median of 0.3, -0.1, 0.5, 0.1
    assert p["cmd_toward_after_seen_median_mps"] == pytest.approx(0.5)   # median of 0.8, 0.2, 0.5
    rt.main(["--pool", str(d / "pol_seed0.json"), str(d / "pol_seed1.json")])
    out = capsys.readouterr().out.splitlines()[-1]
    assert out.startswith("| yield/pol (seeds 0,1; 8 trials) | 66.7 / 50.0 / 33.3 % |")
    assert "| 33.3 % | 1 / 2 (2) | +0.20 m | 0.50 m/s |" in out
    # a file of another policy, or the same seed twice, under the same name is refused, not pooled
    other = json.loads((d / "pol_seed1.json").read_text())
    other["meta"]["checkpoint_sha256"] = "cd"
    (d / "pol_seed2.json").write_text(json.dumps(other))
    with pytest.raises(SystemExit, match="different policies"):
        rt.main(["--pool", str(d / "pol_seed0.json"), str(d / "pol_seed2.json")])
    with pytest.raises(SystemExit, match="trial seed repeated"):
        rt.main(["--pool", str(d / "pol_seed1.json"), str(d / "pol_seed1.json")])
    # the same weights under another file name are the same policy (compare.py's rule): pooled, not refused
    renamed = json.loads((d / "pol_seed1.json").read_text())
    renamed["meta"]["method"] = "checkpoint:model_50_copy.pt"
    (d / "pol_seed1.json").write_text(json.dumps(renamed))
    rt.main(["--pool", str(d / "pol_seed0.json"), str(d / "pol_seed1.json")])
    assert capsys.readouterr().out.splitlines()[-1].startswith("| yield/pol (seeds 0,1; 8 trials) | 66.7 / 50.0 / 33.3 % |")


def _encounter(density, *, initiator=None, sector=None, seen_s=None, robot_mps=None, closing_mps=None,
               course_s=0.0, episode_s=10.0):
    return {"density": density, "violation": initiator is not None, "violation_initiator": initiator,
            "violation_sector": sector, "hit_part_last_seen_s": seen_s, "robot_speed_at_violation_mps": robot_mps,
            "person_approach_mps": closing_mps, "collision_course_time_s": course_s, "episode_time_s": episode_s}


def test_results_table_violation_readout_against_hand_counts(tmp_path, capsys):
    """--violations: who walked into whom and from where, counted by hand, and the collision-course share."""
    rt = _load("results_table")
    trials = [_encounter(0.0, course_s=0.0, episode_s=5.0),   # empty hallway: in the mean, not in the share
              _encounter(1.0, initiator="robot", sector="front", seen_s=0.1, robot_mps=0.9, closing_mps=0.0,
                         course_s=2.0, episode_s=4.0),
              _encounter(1.2, initiator="person", sector="side", seen_s=0.5, robot_mps=0.4, closing_mps=1.0,
                         course_s=1.0, episode_s=6.0),
              _encounter(1.4, initiator="person", sector="rear", seen_s=None, robot_mps=0.6, closing_mps=0.8,
                         course_s=3.0, episode_s=8.0),
              _encounter(1.6, initiator="person", sector="side", seen_s=1.5, robot_mps=0.2, closing_mps=1.2,
                         course_s=0.0, episode_s=2.0)]
    v = rt.violation_readout(trials)
    assert v["sectors"] == {"robot": {"front": 1, "side": 0, "rear": 0}, "person": {"front": 0, "side": 2, "rear": 1}}
    assert v["person_seen_within_1s"] == 1                 # 0.5 s only: never seen and 1.5 s ago do not count
    assert v["person_robot_speed_median_mps"] == pytest.approx(0.4)     # median of 0.4, 0.6, 0.2
    assert v["person_closing_speed_median_mps"] == pytest.approx(1.0)   # median of 1.0, 0.8, 1.2
    assert v["collision_course_mean_s"] == pytest.approx(6.0 / 5)
    assert v["collision_course_share_crowded"] == pytest.approx(6.0 / 20.0)
    path = tmp_path / "pol_seed0.json"
    path.write_text(json.dumps({"meta": {"seed": 0, "method": "checkpoint:m.pt", "checkpoint_sha256": "ab"},
                                "trials": trials}))
    rt.main(["--violations", str(path)])
    out = capsys.readouterr().out.splitlines()[-1]
    assert out == "| " + os.path.basename(str(tmp_path)) + "/pol (seeds 0) | 1 (1 / 0 / 0) | 3 (0 / 2 / 1) | 1 " \
                  "| 0.40 / 1.00 m/s | 1.20 s (30 %) |"
    # an evaluation older than the collision-course metric reads '–' there, the rest as before
    for t in trials:
        del t["collision_course_time_s"]
    assert rt.violation_readout(trials)["collision_course_mean_s"] is None


def _eval_file(path, seed, successes, *, method="checkpoint:model_50.pt", sha="ab" * 32, layout_seed=1,
               crowd=None, sides=None):
    trials = [{"seed": seed, "trial": i, "bin": "=1.0", "density": 1.0, "layout": i % 3, "episode": i,
               "rng_key": 1000 + i, "success": s} for i, s in enumerate(successes)]
    for t, side in zip(trials, sides or []):
        t["traffic_side"] = side
    config = {"scene": {"num_layouts": 3, "layout_seed": layout_seed, "stage_paths": []},
              "task": {"goal_distance_m": 5.0, "episodes_per_layout": 32}}
    if crowd is not None:
        config["crowd"] = crowd
    meta = {"seed": seed, "method": method, "checkpoint_sha256": sha, "config": config}
    path.write_text(json.dumps({"meta": meta, "trials": trials}))
    return str(path)


def test_compare_cli_names_each_side_by_its_weights_and_refuses_a_mixed_side(tmp_path, capsys):
    """benchmarks/compare.py: two checkpoints both named model_50.pt are told apart by their digests; a side whose
    files hold two policies is refused; the same weights under two file names are one policy."""
    cmp = _load("compare")
    a = [_eval_file(tmp_path / f"a{s}.json", s, [True] * 6 + [False] * 2, sha="ab" * 32) for s in (0, 1)]
    b = [_eval_file(tmp_path / f"b{s}.json", s, [True] * 4 + [False] * 4, sha="cd" * 32) for s in (0, 1)]
    res = cmp.main(["--a", *a, "--b", *b])
    head = capsys.readouterr().out.splitlines()[0]
    assert head.startswith("A = checkpoint:model_50.pt (sha256 abababab), B = checkpoint:model_50.pt (sha256 cdcdcdcd)")
    assert (res["=1.0"]["n"], res["=1.0"]["a_only"], res["=1.0"]["b_only"]) == (16, 4, 0)   # trials 4-5 per seed
    mixed = [a[0], _eval_file(tmp_path / "x1.json", 1, [True] * 8, sha="ef" * 32)]
    with pytest.raises(SystemExit, match="different policies"):
        cmp.main(["--a", *mixed, "--b", *b])
    renamed = [a[0], _eval_file(tmp_path / "r1.json", 1, [True] * 8, method="checkpoint:look_tied.pt", sha="ab" * 32)]
    cmp.main(["--a", *renamed, "--b", *b])
    head = capsys.readouterr().out.splitlines()[0]
    assert head.startswith("A = checkpoint:look_tied.pt + checkpoint:model_50.pt (sha256 abababab)")
    # a baseline has no checkpoint: its method is its identity, printed as it is
    base = [_eval_file(tmp_path / f"f{s}.json", s, [False] * 8, method="baseline:freeze", sha=None) for s in (0, 1)]
    cmp.main(["--a", *base, "--b", *b])
    assert capsys.readouterr().out.splitlines()[0].startswith("A = baseline:freeze, B = ")


def test_compare_cli_says_when_the_sides_ran_in_other_crowds_and_keeps_the_trials_asked_for(tmp_path, capsys):
    """A mixed-traffic evaluation against a right-hand one: compare.py names the crowd setting that differs (not
    the density, which the trial sets) and records it; --only traffic_side=right pairs the right-hand trials alone,
    here the 4 of 8 that A won in right-hand traffic against B's 2 of the same 4."""
    cmp = _load("compare")
    sides = ["right", "left"] * 4
    a = [_eval_file(tmp_path / "a0.json", 0, [True, False] * 4, sides=sides,
                    crowd={"traffic_side": "random", "density_ppm2": 1.6})]
    b = [_eval_file(tmp_path / "b0.json", 0, [True, True, False, True] * 2, sha="cd" * 32, sides=["right"] * 8,
                    crowd={"traffic_side": "right", "density_ppm2": 1.0})]
    out = str(tmp_path / "c.json")
    res = cmp.main(["--a", *a, "--b", *b, "--out", out])
    assert "crowd.traffic_side 'random' (A) / 'right' (B)" in capsys.readouterr().err
    assert res["=1.0"]["n"] == 8 and json.load(open(out))["meta"]["conditions_differ"] == [
        "crowd.traffic_side 'random' (A) / 'right' (B)"]
    capsys.readouterr()
    right = cmp.main(["--a", *a, "--b", *b, "--only", "traffic_side=right", "--out", out])["=1.0"]
    assert (right["n"], right["a"], right["b"], right["a_only"], right["b_only"]) == (4, 1.0, 0.5, 2, 0)
    # the kept trials ran in a right-hand crowd on both sides: the side setting is then no difference, the
    # (unrelated) density key never was one
    assert "other conditions" not in capsys.readouterr().err
    assert json.load(open(out))["meta"]["conditions_differ"] == []
    with pytest.raises(SystemExit, match="no trial of B has"):          # B ran in right-hand traffic only
        cmp.main(["--a", *a, "--b", *b, "--only", "traffic_side=left"])
    with pytest.raises(SystemExit, match="no field 'lane'"):
        cmp.main(["--a", *a, "--b", *b, "--only", "lane=1"])
    with pytest.raises(SystemExit, match="expected FIELD=VALUE"):
        cmp.main(["--a", *a, "--b", *b, "--only", "traffic_side"])
    same = [_eval_file(tmp_path / "s0.json", 0, [True] * 8, sha="cd" * 32, crowd={"traffic_side": "random"})]
    capsys.readouterr()
    cmp.main(["--a", *a, "--b", *same])
    assert "other conditions" not in capsys.readouterr().err


def test_compare_cli_refuses_trials_in_other_hallways(tmp_path):
    """The records' layout and episode indices are the same for every --layout_seed: compare.py reads the hallways
    (and the task's geometry) from each file's config and refuses a pair that differs, naming the field."""
    cmp = _load("compare")
    a = [_eval_file(tmp_path / "a0.json", 0, [True] * 8)]
    b = [_eval_file(tmp_path / "b0.json", 0, [False] * 8, sha="cd" * 32, layout_seed=0)]
    with pytest.raises(SystemExit, match="scene.layout_seed is 1 in .*a0.json and 0 in .*b0.json"):
        cmp.main(["--a", *a, "--b", *b])
    same = [_eval_file(tmp_path / "c0.json", 0, [False] * 8, sha="cd" * 32)]
    assert cmp.main(["--a", *a, "--b", *same])["=1.0"]["a_only"] == 8


def test_every_results_tool_refuses_a_file_that_is_not_an_eval_json(tmp_path):
    """A glob such as ``yield/*.json`` also picks up compare.py's reports: compare, results_table, side_vs_outcome
    and outcome_overlap name the file and what it is instead of failing on a missing key."""
    cmp = _load("compare")
    a = [_eval_file(tmp_path / "a0.json", 0, [True] * 8)]
    b = [_eval_file(tmp_path / "b0.json", 0, [False] * 8, sha="cd" * 32)]
    report = str(tmp_path / "compare_a_vs_b.json")
    cmp.main(["--a", *a, "--b", *b, "--out", report])
    truncated = tmp_path / "cut.json"
    truncated.write_text('{"meta": {')
    table, side, overlap = _load("results_table"), _load("side_vs_outcome"), _load("outcome_overlap")
    runs = [lambda f: cmp.main(["--a", *a, "--b", f]),
            lambda f: table.main(["--pool", a[0], f]),
            lambda f: side.main(["--run", "x", f, "--run", "y", *a, "--run", "z", *b]),
            lambda f: overlap.main([a[0], f])]
    for run in runs:
        with pytest.raises(SystemExit, match=r"compare_a_vs_b.json: a compare.py report; expected an eval JSON"):
            run(report)
        with pytest.raises(SystemExit, match=r"cut.json: not a readable eval JSON"):
            run(str(truncated))


def test_pool_pairs_sums_the_discordant_trials_as_compare_does_over_seeds(tmp_path):
    """benchmarks/pool_pairs.py against compare.py itself: the reports of seed 0 and of seed 1, pooled, give the
    counts, difference and McNemar p of one comparison over both seeds (the same sum, made by another path). A
    report given twice, two reports against one reference, and a file that is not a report are refused."""
    cmp, pp = _load("compare"), _load("pool_pairs")
    a = [_eval_file(tmp_path / f"a{s}.json", s, [True] * 6 + [False, s == 0] + [True] * 4, sha="ab" * 32) for s in (0, 1)]
    b = [_eval_file(tmp_path / f"b{s}.json", s, [True] * 3 + [False] * 3 + [s == 1, False] + [True, False, True, s == 1],
                    sha="cd" * 32) for s in (0, 1)]
    for s in (0, 1):
        cmp.main(["--a", a[s], "--b", b[s], "--out", str(tmp_path / f"r{s}.json")])
    both = cmp.main(["--a", *a, "--b", *b])["=1.0"]
    pooled = pp.main([str(tmp_path / "r0.json"), str(tmp_path / "r1.json"), "--out", str(tmp_path / "p.json")])
    for b_ in ("=1.0", "all"):
        r = pooled[b_]
        assert (r["n"], r["a_only"], r["b_only"]) == (both["n"], both["a_only"], both["b_only"]) == (24, 10, 1)
        assert r["diff"] == pytest.approx(both["diff"]) and r["mcnemar_p"] == pytest.approx(both["mcnemar_p"])
    assert pooled["=1.0"]["per_pair"] == pytest.approx([6 / 12, 3 / 12])      # by hand: 6 / 0 at seed 0, 4 / 1 at 1
    # over pairs: the patterns +-0.5 +-0.25 sum to 0.75, 0.25, -0.25, -0.75; two reach |0.75| -> p = 2 / 4
    assert pooled["=1.0"]["pairs_mean"] == pytest.approx(0.375) and pooled["=1.0"]["pairs_sign_flip_p"] == 0.5
    assert json.load(open(tmp_path / "p.json"))["bins"]["all"]["a_only"] == 10
    with pytest.raises(SystemExit, match="not independent"):
        pp.main([str(tmp_path / "r0.json"), str(tmp_path / "r0.json")])
    other = _eval_file(tmp_path / "c0.json", 0, [True] * 12, sha="ef" * 32)      # a second run against b's seed 0
    cmp.main(["--a", other, "--b", b[0], "--out", str(tmp_path / "shared_b.json")])
    with pytest.raises(SystemExit, match=r"both use .*b0.json"):
        pp.main([str(tmp_path / "r0.json"), str(tmp_path / "shared_b.json")])
    with pytest.raises(SystemExit, match="not a compare.py report"):
        pp.main([a[0]])


def test_critic_explained_variance_returns_against_hand_sums():
    """benchmarks/critic_explained_variance.py: the return rsl-rl's PPO targets at lambda = 1, by hand for one
    world over four steps (an episode end cuts it, a time-out bootstraps from the next value), and the explained
    variance's two ends (V = R gives 1, V = mean(R) gives 0)."""
    import torch

    cev = _load("critic_explained_variance")
    g = 0.5
    r = torch.tensor([[1.0], [2.0], [4.0], [8.0]])
    done = torch.tensor([[0.0], [1.0], [1.0], [0.0]])             # step 1 ends an episode, step 2 times out
    time_out = torch.tensor([[0.0], [0.0], [1.0], [0.0]])
    next_v = torch.tensor([[0.0], [0.0], [10.0], [0.0]])          # V(s_3) after the time-out, as rsl-rl takes it
    last_v = torch.tensor([16.0])
    R = cev.discounted_returns(r, done, time_out, next_v, last_v, g)
    r3 = 8.0 + g * 16.0                                            # 16
    r2 = 4.0 + g * 10.0                                            # the time-out's bootstrap, then cut: 9
    r1 = 2.0                                                       # the episode ended here
    r0 = 1.0 + g * r1                                              # 2
    assert R[:, 0].tolist() == pytest.approx([r0, r1, r2, r3])
    x = torch.tensor([1.0, 3.0, 2.0, 6.0])
    assert cev.explained_variance(x, x) == pytest.approx(1.0)
    assert cev.explained_variance(x, torch.full_like(x, float(x.mean()))) == pytest.approx(0.0)


def test_critic_explained_variance_world_bootstrap_brackets_the_estimate():
    """The world bootstrap's interval holds the full-sample explained variance, and the gain over a worse value
    (noise that predicts nothing) is positive throughout."""
    import torch

    cev = _load("critic_explained_variance")
    g = torch.Generator().manual_seed(0)
    R = torch.randn(50, 16, generator=g)
    V = R + 0.5 * torch.randn(50, 16, generator=g)                 # explains about 0.8
    worse = 0.5 * torch.randn(50, 16, generator=g)                 # explains nothing
    ci, gap = cev.world_bootstrap_ci(R, V, worse, n_boot=300)
    ev = cev.explained_variance(R.reshape(-1), V.reshape(-1))
    assert ci[0] <= ev <= ci[1] and 0.6 < ev < 0.95, (ci, ev)
    assert gap[0] > 0.5, gap


def test_inattentive_dose_splits_each_level_at_its_median_and_permutes_within_levels():
    """benchmarks/inattentive_dose.py on constructed trials: the per-level median split by hand, a level whose count
    does not vary left out of the pooled split, success that falls with the count (p at the permutation floor) and
    success unrelated to it by construction (score 0, p = 1)."""
    dz = _load("inattentive_dose")
    t = lambda d, c, s: {"density": d, "num_inattentive": c, "success": s}  # noqa: E731
    falls = ([t(0.0, 0, True)] * 4
             + [t(0.6, c, c <= 1) for c in (0, 1, 1, 2, 3, 3)]        # median 1.5: 3/3 below, 0/3 above
             + [t(1.2, c, c <= 4) for c in (3, 4, 4, 5, 6, 7, 5, 4)])  # median 4.5: 4/4, 0/4
    r = dz.dose(falls, permutations=2000)
    lv = {x["density"]: x for x in r["levels"]}
    assert (lv[0.6]["count_median"], lv[0.6]["n_low"], lv[0.6]["success_low"], lv[0.6]["n_high"],
            lv[0.6]["success_high"]) == (1.5, 3, 3, 3, 0)
    assert (lv[1.2]["count_median"], lv[1.2]["success_low"], lv[1.2]["success_high"]) == (4.5, 4, 0)
    assert not lv[0.0]["varies"] and r["pooled"] == {"n_low": 7, "success_low": 7, "n_high": 7, "success_high": 0}
    # score: sum of (count - level mean) over the successes; 0.6: mean 5/3, successes 0,1,1 -> -3; 1.2: mean 4.75,
    # successes 3,4,4,4 -> -4: -7 by hand; of the C(6,3) x C(8,4) = 1,400 splits two are as far (this one and the
    # one with the largest counts succeeding, +3 + 4), so p is about 2 / 1,400
    assert r["score"] == pytest.approx(-7.0)
    assert 0.0005 < r["p_permutation"] < 0.01
    # slope: -7 over the squared centred counts, 66 / 9 at 0.6 and 11.5 at 1.2
    assert r["slope_per_person"] == pytest.approx(-7.0 / (66 / 9 + 11.5))
    unrelated = [t(1.0, c, s) for c, s in ((0, True), (0, False), (4, True), (4, False), (2, True), (2, False))]
    u = dz.dose(unrelated, permutations=500)
    assert u["score"] == pytest.approx(0.0) and u["p_permutation"] == 1.0


def test_inattentive_dose_slope_difference_on_paired_trials():
    """--vs: A's within-level slope minus B's on the same trials. B succeeds everywhere (slope 0), A only where the
    count is at most 1: the difference is A's own slope by hand, and p is small; A against itself gives 0 and p = 1;
    a trial whose count differs between the files is refused."""
    dz = _load("inattentive_dose")

    def trial(i, c, s):
        return {"seed": 0, "trial": i, "density": 0.6, "bin": "<1.0", "layout": 0, "episode": i, "rng_key": i,
                "num_inattentive": c, "success": s}
    counts = [0, 1, 1, 2, 3, 3] * 4
    a = [trial(i, c, c <= 1) for i, c in enumerate(counts)]
    b = [trial(i, c, True) for i, c in enumerate(counts)]
    r = dz.slope_difference(a, b, permutations=2000)
    # per block of six: successes 0, 1, 1 -> centred sum -3; squared centred counts 66 / 9 (mean 5/3)
    assert r["slope_difference"] == pytest.approx(-3.0 / (66 / 9))
    assert r["slope_difference"] == pytest.approx(dz.dose(a)["slope_per_person"])
    assert r["trials"] == 24 and r["p_permutation"] < 0.01
    same = dz.slope_difference(a, a, permutations=200)
    assert same["slope_difference"] == 0.0 and same["p_permutation"] == 1.0
    with pytest.raises(SystemExit, match="not the same crowd"):
        dz.slope_difference(a, [{**t, "num_inattentive": t["num_inattentive"] + (t["trial"] == 3)} for t in b])


def test_inattentive_dose_recounts_an_old_file_from_its_trials_and_refuses_another_crowd(tmp_path):
    """Files made before the records kept the crowd classes are recounted by resetting a CPU env to their trials:
    on a real evaluation (4 worlds) the recount with another number of worlds (3) gives every trial's recorded
    num_standing / num_inattentive, and a record whose head count was changed is refused."""
    from warpcrowd import evaluation as ev
    from warpcrowd.baselines import make_baseline
    from warpcrowd.config import WarpCrowdConfig
    from warpcrowd.task import WarpCrowdEnv

    dz = _load("inattentive_dose")
    cfg = WarpCrowdConfig(num_envs=4, device="cpu", seed=3)
    cfg.crowd.max_pedestrians, cfg.scene.num_layouts, cfg.scene.layout_seed = 12, 4, 1
    cfg.task.episode_length_s = 1.0
    cfg.validate()
    env = WarpCrowdEnv(cfg, render_depth=False)
    specs = [s for s in ev.trial_grid(27, 3, len(env.layouts), env.episodes.episodes_per_layout) if s.density_ppm2 > 0]
    recs = ev.evaluate(env, make_baseline("freeze", env), specs[:7], progress=False)["trials"]
    old = [{k: v for k, v in r.items() if k not in ("num_standing", "num_inattentive")} for r in recs]
    again = dz.recount({"config": cfg.to_dict()}, old, num_envs=3)
    assert [(a["num_standing"], a["num_inattentive"]) for a in again] == \
        [(r["num_standing"], r["num_inattentive"]) for r in recs]
    assert sum(r["num_inattentive"] for r in recs) > 0
    old[2] = {**old[2], "num_pedestrians": old[2]["num_pedestrians"] + 1}
    with pytest.raises(SystemExit, match="not the same crowd"):
        dz.recount({"config": cfg.to_dict()}, old, num_envs=3)


def test_imitation_gap_summary_against_hand_values():
    """benchmarks/imitation_gap.py: per-action squared differences from the planner's labels, the student clamped to
    [-1, 1] as the env executes it, and the commanded speeds split where the planner stands (a0 = -1: 0 m/s)."""
    import torch

    gap = _load("imitation_gap")
    expert = torch.zeros(5, 2, 3)                    # T = 5 steps, N = 2 worlds
    expert[:2, :, 0] = -1.0                          # the first two steps: dwa stands
    student = expert.clone()
    student[..., 1] += 0.5                           # heading off by 0.5 everywhere
    student[:2, :, 0] = 3.0                          # drives at top speed where dwa stands (clamped to 1)
    r = gap.gap_summary(student, expert, v_max=1.2)
    assert r["per_action"]["heading"]["mse"] == pytest.approx(0.25)
    assert r["per_action"]["camera"]["mse"] == 0.0
    assert r["per_action"]["speed"]["mse"] == pytest.approx(4.0 * 2 / 5)      # (1 - (-1))^2 on 2 of 5 steps
    assert r["mse"] == pytest.approx((0.25 + 1.6) / 3)
    assert r["dwa_waits_share"] == pytest.approx(0.4)
    w, d = r["where_dwa_waits"], r["where_dwa_drives"]
    assert (w["steps"], w["speed_mps_policy"], w["speed_mps_dwa"]) == (4, pytest.approx(1.2), pytest.approx(0.0))
    assert (d["steps"], d["speed_mps_policy"], d["speed_mps_dwa"]) == (6, pytest.approx(0.6), pytest.approx(0.6))
    lo, hi = r["per_action"]["heading"]["mse_ci95"]
    assert lo == pytest.approx(0.25) and hi == pytest.approx(0.25)             # every world alike: no spread


def test_imitation_fit_learns_a_function_of_its_inputs_and_not_noise():
    """imitation_gap.py --fit's regressor: a label that is a smooth function of the inputs is fitted to a small share
    of its variance on held-out samples; a label independent of them is not (its held-out MSE stays near its variance)."""
    import torch

    gap = _load("imitation_gap")
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3000, 6, generator=g)
    y = torch.stack([torch.tanh(x[:, 0] - x[:, 1]), 0.5 * x[:, 2] * x[:, 3].sign(),
                     torch.rand(3000, generator=g) * 2 - 1], 1)
    mse = gap.fit_mlp(x[:2000], y[:2000], x[2000:], y[2000:], epochs=20)
    share = mse / y[2000:].var(0)
    assert share[0] < 0.15 and share[1] < 0.4          # seed 0: 0.08 and 0.29 (one network fits all three)
    assert share[2] > 0.9
    with pytest.raises(SystemExit):
        gap.main(["--fit", "--checkpoint", __file__])          # one mode or the other
    with pytest.raises(SystemExit):
        gap.main(["--fit", "--num_envs", "2"])                 # every fourth world is held out
