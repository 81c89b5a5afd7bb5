"""Export a warpcrowd checkpoint's actor to TorchScript and ONNX (no auxiliary heads), atomically.

    python train/export.py --checkpoint checkpoints/h200_5m_paper/model_49.pt --out checkpoints/h200_5m_paper
    python train/export.py --checkpoint checkpoints/h200_5m_paper/model_49.pt --mirror --out exported_left

``--mirror`` exports the policy's mirror image (warpcrowd.mirror.MirroredActor), for a crowd that keeps left: the
weights that learned a right-hand crowd, as one file (``"mirrored": true`` in its input layout).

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


def main(argv=None):
    p = StrictParser(description=__doc__)
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--mirror", action="store_true", help="export the policy's mirror image (for left-hand traffic)")
    args = p.parse_args(argv)
    import torch

    from warpcrowd.checkpoint import load_checkpoint, stored_warpcrowd_cfg
    from warpcrowd.config import CrowdConfig, SceneConfig, WarpCrowdConfig
    from warpcrowd.evaluation import load_policy
    from warpcrowd.policy import export_policy, onnx_actions
    from warpcrowd.task import WarpCrowdEnv

    trained_cfg = stored_warpcrowd_cfg(load_checkpoint(args.checkpoint))   # fails early, clearly, on a bad file
    env = WarpCrowdEnv(WarpCrowdConfig(num_envs=1, device="cpu", scene=SceneConfig(num_layouts=2),
                                       crowd=CrowdConfig(max_pedestrians=8)))
    policy = load_policy(args.checkpoint, env)
    obs = env.get_observations()
    actor = policy.actor
    if args.mirror:
        from warpcrowd.mirror import MirroredActor, mirrored

        actor, policy = MirroredActor(actor, obs), mirrored(policy)
    paths = export_policy(actor, args.out, trained_cfg=trained_cfg)
    diff = float(abs(torch.as_tensor(onnx_actions(paths["onnx"], obs)) - policy(obs)).max())
    print(f"[warpcrowd] exported {paths}; ONNX vs torch max |diff| = {diff:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
