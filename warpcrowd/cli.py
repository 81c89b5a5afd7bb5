"""Command-line flags shared by ``train/run.py``, ``train/eval.py`` and ``train/play.py``.

Flags map onto the config tree (``WarpCrowdConfig``); every value is validated there, so a bad value
fails with the field's name and allowed range. Unknown flags and abbreviations are refused with the
closest valid spelling suggested.
"""

from __future__ import annotations

import argparse
import difflib
import sys

from warpcrowd.config import ConfigError, CrowdConfig, PhysicsConfig, SceneConfig, WarpCrowdConfig


class StrictParser(argparse.ArgumentParser):
    """argparse without abbreviations; an unknown flag names the closest known one."""

    def __init__(self, *a, **k):
        k.setdefault("allow_abbrev", False)
        super().__init__(*a, **k)

    def parse_args(self, args=None, namespace=None):
        ns, extra = self.parse_known_args(args, namespace)
        if extra:
            known = [s for a in self._actions for s in a.option_strings]
            msgs = []
            for e in extra:
                flag = e.split("=")[0]
                close = difflib.get_close_matches(flag, known, n=1)
                msgs.append(f"{e!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
            self.error("unrecognized arguments: " + ", ".join(msgs))
        return ns


def density_arg(text: str) -> tuple[float, float]:
    """'1.0' -> (1.0, 1.0); '0.5:1.6' -> (0.5, 1.6) persons/m^2."""
    try:
        parts = [float(x) for x in text.split(":")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--density {text!r}: expected a number or LOW:HIGH in persons/m^2")
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"--density {text!r}: expected a number or LOW:HIGH")
    return parts[0], parts[1]


def add_common_args(p: argparse.ArgumentParser, num_envs_default: int = 200):
    p.add_argument("--num_envs", type=int, default=num_envs_default, help="parallel worlds")
    p.add_argument("--device", type=str, default=None, help="cpu | cuda | cuda:N (default: cuda if available)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--physics_hz", type=float, default=PhysicsConfig.physics_hz, help="physics rate [Hz] (paper: 100)")
    p.add_argument("--substeps", type=int, default=PhysicsConfig.substeps, help="substeps per physics step (paper: 4)")
    p.add_argument("--xpbd_iterations", type=int, default=PhysicsConfig.xpbd_iterations)
    p.add_argument("--max_pedestrians", type=int, default=CrowdConfig.max_pedestrians, help="crowd slots per world")
    p.add_argument("--num_layouts", type=int, default=SceneConfig.num_layouts, help="generated hallway stages")
    p.add_argument("--layout_seed", type=int, default=SceneConfig.layout_seed)
    p.add_argument("--stage_dir", type=str, default=None, help="folder for the generated .usda hallways")
    p.add_argument("--scene", type=str, action="append", default=None,
                   help="run in this hallway stage (.usda) instead of the generated set; repeatable")
    p.add_argument("--headless", action="store_true", help="accepted for Isaac users; warpcrowd never opens a window")
    return p


def config_from_args(args, base: WarpCrowdConfig | None = None) -> WarpCrowdConfig:
    """Apply the common flags to ``base`` (default config) and validate the result."""
    cfg = base or WarpCrowdConfig()
    cfg.num_envs = args.num_envs
    cfg.device = args.device
    cfg.seed = args.seed
    cfg.physics.physics_hz = args.physics_hz
    cfg.physics.substeps = args.substeps
    cfg.physics.xpbd_iterations = args.xpbd_iterations
    cfg.crowd.max_pedestrians = args.max_pedestrians
    cfg.scene.num_layouts = args.num_layouts
    cfg.scene.layout_seed = args.layout_seed
    cfg.scene.stage_dir = args.stage_dir
    if args.scene:
        cfg.scene.stage_paths = list(args.scene)
    if getattr(args, "density", None) is not None:
        lo, hi = args.density
        cfg.crowd.density_ppm2 = lo
        cfg.crowd.density_range_ppm2 = None if lo == hi else (lo, hi)
    cfg.validate()
    return cfg


def run_main(main):
    """Run ``main()``; configuration errors print one clear line and exit with status 2."""
    try:
        return main()
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
