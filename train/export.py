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
that supplies the observation shapes; the ONNX export is checked against the torch policy (max |diff|).
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpcrowd.cli import StrictParser, run_main  # noqa: E402


def parse(argv=None):
    p = StrictParser(description=__doc__)
    p.add_argument("--checkpoint", required=True, nargs="+",
                   help="checkpoint(s); several: export their ensemble, the mean of their actions")
    p.add_argument("--out", required=True)
    p.add_argument("--mirror", action="store_true", help="export the policy's mirror image (for left-hand traffic)")
    return p.parse_args(argv)


def main(argv=None):
    args = parse(argv)
    import torch

    from warpcrowd.checkpoint import load_checkpoint, stored_warpcrowd_cfg
    from warpcrowd.config import CrowdConfig, SceneConfig, WarpCrowdConfig
    from warpcrowd.evaluation import load_policy
    from warpcrowd.policy import export_policy, onnx_actions
    from warpcrowd.task import WarpCrowdEnv
    from warpcrowd.trained import ensemble_cfg, resolve_checkpoints

    args.checkpoint = resolve_checkpoints(args.checkpoint)  # a directory: its newest model_<it>.pt
    trained_cfg = stored_warpcrowd_cfg(load_checkpoint(args.checkpoint[0]))   # fails early, clearly, on a bad file
    ensemble_cfg(args.checkpoint)                          # an ensemble's members trained in the same dynamics
    env = WarpCrowdEnv(WarpCrowdConfig(num_envs=1, device="cpu", scene=SceneConfig(num_layouts=2),
                                       crowd=CrowdConfig(max_pedestrians=8)))
    members = [load_policy(path, env) for path in args.checkpoint]
    obs = env.get_observations()
    policy, actor = members[0], members[0].actor
    if len(members) > 1:
        from warpcrowd.ensemble import EnsembleActor, averaged

        policy, actor = averaged(members), EnsembleActor([m.actor for m in members])
    if args.mirror:
        from warpcrowd.mirror import MirroredActor, mirrored

        actor, policy = MirroredActor(actor, obs), mirrored(policy)
    paths = export_policy(actor, args.out, trained_cfg=trained_cfg)
    diff = float(abs(torch.as_tensor(onnx_actions(paths["onnx"], obs)) - policy(obs)).max())
    print(f"[warpcrowd] exported {paths}; ONNX vs torch max |diff| = {diff:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
