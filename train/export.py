"""Export a warpcrowd checkpoint's actor to TorchScript and ONNX (no auxiliary heads), atomically.

    python train/export.py --checkpoint checkpoints/h200_5m_paper/model_49.pt --out checkpoints/h200_5m_paper
    python train/export.py --checkpoint checkpoints/h200_5m_paper/model_49.pt --mirror --out exported_left
    python train/export.py --checkpoint run_a/model_50.pt run_b/model_50.pt run_c/model_50.pt --out exported_ensemble

``--mirror`` exports the policy's mirror image (warpcrowd.mirror.MirroredActor), for a crowd that keeps left: the
weights that learned a right-hand crowd, as one file (``"mirrored": true`` in its input layout). Several
checkpoints export their ensemble (warpcrowd.ensemble.EnsembleActor: the mean of their actions) as one file
(``"ensemble_size"`` in its input layout); their stored configs must agree on the dynamics (as in train/eval.py),
and the first one's goes into the export.

The run's config stored in the checkpoint goes into the export's input layout (``warpcrowd_cfg``), so that
``train/eval.py`` of the exported file evaluates it on the robot it was trained for (e.g. with the camera tied
to the motion). The actor is rebuilt from the runner config stored in the checkpoint (weights-only load) on a tiny CPU env
that supplies the observation shapes; the ONNX export is checked against the torch policy (max |diff| must be
finite and at most 1e-4, else nothing is written and it exits 2). A checkpoint that cannot be exported (NaN weights,
a TorchScript policy.pt instead of a model_N.pt, ``--mirror`` of an actor that reads the privileged group, ensemble
members that read other observation groups, ``--out`` naming a file) is one line on stderr and exit status 2.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpcrowd.cli import StrictParser, check_parent_writable, run_main  # noqa: E402

# max |ONNX - torch| of the exported actions on the test observation (the exporters reproduce torch to ~1e-6)
MAX_EXPORT_DIFF = 1e-4
EXPORT_FILES = ("policy.pt", "policy.onnx", "policy_io.json")


def parse(argv=None):
    p = StrictParser(description=__doc__)
    p.add_argument("--checkpoint", required=True, nargs="+",
                   help="checkpoint(s); several: export their ensemble, the mean of their actions")
    p.add_argument("--out", required=True, help="folder for policy.pt, policy.onnx, policy_io.json (made if missing)")
    p.add_argument("--mirror", action="store_true", help="export the policy's mirror image (for left-hand traffic)")
    return p.parse_args(argv)


def check_out_dir(out: str) -> None:
    """``--out`` must be a folder or a path where one can be made: an existing file, or a file where a parent
    folder would have to be, is a ConfigError (before any work)."""
    from warpcrowd.config import ConfigError

    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError(f"--out {out!r} is an existing file; give a folder (made if missing) for the exported "
                          f"{', '.join(EXPORT_FILES)}")
    in_the_way = [f for f in EXPORT_FILES + ("policy.onnx.data",) if os.path.isdir(os.path.join(out, f))]
    if in_the_way:
        raise ConfigError(f"--out {out!r} holds folders named {in_the_way}, where the export's files go")
    check_parent_writable("--out", out)


def main(argv=None):
    args = parse(argv)
    check_out_dir(args.out)                               # before anything is loaded or built
    import math
    import shutil
    import tempfile

    import torch

    from warpcrowd.checkpoint import CheckpointError, load_checkpoint, stored_warpcrowd_cfg
    from warpcrowd.config import ConfigError, CrowdConfig, SceneConfig, WarpCrowdConfig
    from warpcrowd.evaluation import load_policy
    from warpcrowd.policy import actor_io, export_policy, onnx_actions
    from warpcrowd.task import WarpCrowdEnv
    from warpcrowd.trained import ensemble_cfg, resolve_checkpoints

    args.checkpoint = resolve_checkpoints(args.checkpoint)  # a directory: its newest model_<it>.pt
    trained_cfg = stored_warpcrowd_cfg(load_checkpoint(args.checkpoint[0]))   # fails early, clearly, on a bad file
    ensemble_cfg(args.checkpoint)                          # an ensemble's members trained in the same dynamics
    env = WarpCrowdEnv(WarpCrowdConfig(num_envs=1, device="cpu", scene=SceneConfig(num_layouts=2),
                                       crowd=CrowdConfig(max_pedestrians=8)))
    members = [load_policy(path, env) for path in args.checkpoint]   # refuses non-finite or non-tensor weights
    obs = env.get_observations()
    policy, actor = members[0], members[0].actor
    names = ", ".join(map(repr, args.checkpoint))
    if len(members) > 1:
        from warpcrowd.ensemble import EnsembleActor, averaged

        first = actor_io(members[0].actor)
        for path, m in zip(args.checkpoint[1:], members[1:]):
            io = actor_io(m.actor)
            for key in first:
                if io.get(key) != first[key]:
                    raise ConfigError(f"--checkpoint: ensemble member {path!r} reads {key}={io.get(key)!r}, "
                                      f"{args.checkpoint[0]!r} reads {first[key]!r}; an ensemble's members must "
                                      "read the same observation groups")
        try:
            policy, actor = averaged(members), EnsembleActor([m.actor for m in members])
        except ValueError as e:
            raise ConfigError(f"--checkpoint: the ensemble of {names} cannot be exported: {e}") from None
    if args.mirror:
        from warpcrowd.mirror import MirroredActor, mirrored

        try:
            actor, policy = MirroredActor(actor, obs), mirrored(policy)
        except ValueError as e:
            raise ConfigError(f"--mirror: {names} cannot be mirrored: {e} (an actor that reads the privileged group "
                              "has no mirror image)") from None
    with torch.inference_mode():
        ref = policy(obs)
    if not bool(torch.isfinite(ref).all()):
        raise CheckpointError(f"checkpoint {names}: the policy's actions on a test observation are not finite "
                              f"({ref.tolist()}); nothing exported")
    # Export into a staging folder beside --out, check the ONNX file there, and only then move the files into --out:
    # a failed check leaves --out (and an earlier export in it) as it was.
    out = os.path.abspath(args.out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    staging = tempfile.mkdtemp(prefix=f".{os.path.basename(out)}.export-", dir=os.path.dirname(out))
    try:
        staged = export_policy(actor, staging, trained_cfg=trained_cfg)
        diff = float((torch.as_tensor(onnx_actions(staged["onnx"], obs)) - ref).abs().max())
        if not (math.isfinite(diff) and diff <= MAX_EXPORT_DIFF):
            raise CheckpointError(f"checkpoint {names}: the ONNX export's actions differ from the torch policy's by "
                                  f"max |diff| = {diff:.2e} (allowed {MAX_EXPORT_DIFF:.0e}); nothing written to "
                                  f"{args.out!r}")
        os.makedirs(out, exist_ok=True)
        paths = {}
        for key, name in (("jit", "policy.pt"), ("onnx", "policy.onnx"), ("io", "policy_io.json")):
            paths[key] = os.path.join(args.out, name)
            os.replace(staged[key], paths[key])
        stale = paths["onnx"] + ".data"                  # from an export that kept the sidecar; ours never uses it
        if os.path.exists(stale):
            os.remove(stale)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    print(f"[warpcrowd] exported {paths}; ONNX vs torch max |diff| = {diff:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
