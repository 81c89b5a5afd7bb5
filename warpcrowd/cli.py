"""Command-line flags shared by ``train/run.py``, ``train/eval.py`` and ``train/play.py``.

Flags map onto the config tree (``WarpCrowdConfig``); every value is validated there, so a bad value
fails with the field's name and allowed range. Unknown flags and abbreviations are refused with the
closest valid spelling suggested.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
import os
import sys

from warpcrowd.config import (ConfigError, CrowdConfig, PhysicsConfig, SceneConfig, WarpCrowdConfig, json_value,
                              not_a_section_message)


class StrictParser(argparse.ArgumentParser):
    """argparse without abbreviations; an unknown flag names the closest known one."""

    def __init__(self, *a, **k):
        k.setdefault("allow_abbrev", False)
        super().__init__(*a, **k)

    def parse_args(self, args=None, namespace=None):
        ns, extra = self.parse_known_args(args, namespace)
        ns._explicit = self.explicit_dests(sys.argv[1:] if args is None else args)
        if extra:
            known = [s for a in self._actions for s in a.option_strings]
            msgs = []
            for e in extra:
                flag = e.split("=")[0]
                close = difflib.get_close_matches(flag, known, n=1)
                msgs.append(f"{e!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
            self.error("unrecognized arguments: " + ", ".join(msgs))
        return ns

    def explicit_dests(self, argv) -> set[str]:
        """Destinations of the flags given on the command line (not their defaults); no abbreviations exist."""
        found = set()
        for tok in argv:
            if isinstance(tok, str) and tok.startswith("-"):
                action = self._option_string_actions.get(tok.split("=")[0])
                if action is not None:
                    found.add(action.dest)
        return found


def density_arg(text: str) -> tuple[float, float]:
    """'1.0' -> (1.0, 1.0); '0.5:1.6' -> (0.5, 1.6): a value or a range, e.g. persons/m^2 or a scale factor.
    argparse names the flag in its error ("argument --density: ...")."""
    try:
        parts = [float(x) for x in text.split(":")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number or LOW:HIGH")
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number or LOW:HIGH")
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
    p.add_argument("--layout_seed", type=int, default=SceneConfig.layout_seed,
                   help="seed of the generated hallway set (default %(default)s; training uses 0, and train/eval.py's "
                        "default 1 is a set training never saw)")
    p.add_argument("--stage_dir", type=str, default=None, help="folder for the generated .usda hallways")
    p.add_argument("--scene", type=str, action="append", default=None,
                   help="run in this hallway stage (.usda) instead of the generated set; repeatable")
    p.add_argument("--headless", action="store_true", help="accepted for Isaac users; warpcrowd never opens a window")
    return p


def add_config_arg(p: argparse.ArgumentParser):
    p.add_argument("--config", type=str, default=None,
                   help="JSON config file (e.g. from python -m warpcrowd.calibrate); flags given here override it")
    return p


def add_set_arg(p: argparse.ArgumentParser, example: str):
    p.add_argument("--set", type=str, action="append", default=[], metavar="KEY=VALUE",
                   help=f"config override, e.g. --set {example} (repeatable; values as JSON; applied last)")
    return p


def apply_overrides(cfg: WarpCrowdConfig, items: list[str]) -> None:
    """``section.field=value`` (value parsed as JSON, else a string) onto the config tree, then validated."""
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. task.episode_length_s=10")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        obj = cfg
        for name in parts[:-1]:
            sections = [f.name for f in dataclasses.fields(obj) if dataclasses.is_dataclass(getattr(obj, f.name))]
            if name not in sections:
                raise ConfigError(f"--set {item!r}: unknown config section {name!r}; allowed {sorted(sections)}")
            obj = getattr(obj, name)
        leaf = parts[-1]
        fields = {f.name: f for f in dataclasses.fields(obj)}
        if leaf not in fields:
            raise ConfigError(f"--set {item!r}: unknown key {leaf!r}; allowed {sorted(fields)}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        if dataclasses.is_dataclass(getattr(obj, leaf)):     # a whole section (--set crowd=5): set its fields
            raise ConfigError(f"--set {item!r}: " + not_a_section_message(".".join(parts), value,
                                                                         type(getattr(obj, leaf))))
        setattr(obj, leaf, json_value(fields[leaf], value))
    cfg.validate()


def load_config_file(path: str) -> WarpCrowdConfig:
    """A ``WarpCrowdConfig`` from a JSON file: a (partial) nested config dict, keys as in ``to_dict()``;
    a top-level ``"meta"`` entry (provenance, e.g. of a calibration) is ignored. Missing values keep defaults."""
    import json

    if not os.path.isfile(path):
        raise ConfigError(f"--config {path!r}: no such file")
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, ValueError) as e:
        raise ConfigError(f"--config {path!r}: not a readable JSON file ({e})")
    if not isinstance(data, dict):
        raise ConfigError(f"--config {path!r}: expected a JSON object of config sections, got {type(data).__name__}")
    data = {k: v for k, v in data.items() if k != "meta"}
    try:
        return WarpCrowdConfig.from_dict(data)
    except TypeError as e:
        raise ConfigError(f"--config {path!r}: {e}")


def config_from_args(args, base: WarpCrowdConfig | None = None) -> WarpCrowdConfig:
    """Apply the common flags to ``base`` (default config) and validate the result.

    With ``--config FILE`` (``add_config_arg``) the file is the base and only the flags given on the command
    line are applied over it; without it every common flag (given or default) is applied, as before.
    """
    path = getattr(args, "config", None)
    if path is not None and base is None:
        base = load_config_file(path)
    explicit = getattr(args, "_explicit", None)

    def given(dest):
        return path is None or explicit is None or dest in explicit

    cfg = base or WarpCrowdConfig()
    for dest, section, name in (("num_envs", None, "num_envs"), ("device", None, "device"), ("seed", None, "seed"),
                                ("physics_hz", "physics", "physics_hz"), ("substeps", "physics", "substeps"),
                                ("xpbd_iterations", "physics", "xpbd_iterations"),
                                ("max_pedestrians", "crowd", "max_pedestrians"),
                                ("num_layouts", "scene", "num_layouts"), ("layout_seed", "scene", "layout_seed"),
                                ("stage_dir", "scene", "stage_dir")):
        if given(dest):
            setattr(cfg if section is None else getattr(cfg, section), name, getattr(args, dest))
    if args.scene:
        cfg.scene.stage_paths = list(args.scene)
    if getattr(args, "density", None) is not None:
        lo, hi = args.density
        cfg.crowd.density_ppm2 = lo
        cfg.crowd.density_range_ppm2 = None if lo == hi else (lo, hi)
    cfg.validate()
    return cfg


# Errors that mean bad input, each naming the field or file and what is wrong: a command prints them as one line.
# train/eval.py and train/play.py refuse --mirror without --checkpoint with this message
MIRROR_NEEDS_CHECKPOINT = ("--mirror needs --checkpoint: the baselines read the world's state, not only the "
                           "observations, so their mirror image is not defined")

USER_ERRORS = (("warpcrowd.config", "ConfigError"), ("warpcrowd.checkpoint", "CheckpointError"),
               ("scenes_usd.usd_io", "StageError"), ("warpcrowd.recording", "RecordingError"))


def check_parent_writable(flag: str, path: str) -> None:
    """A ConfigError now, not after the work: the nearest existing folder above ``path`` (missing ones are made
    later) must be a folder and writable."""
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ConfigError(f"{flag} {path!r}: {parent!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {path!r}: folder {parent!r} is not writable")


def user_errors() -> tuple[type[BaseException], ...]:
    """The bad-input exception classes of the modules loaded so far (one not loaded cannot have raised)."""
    return tuple(getattr(sys.modules[mod], name) for mod, name in USER_ERRORS if mod in sys.modules)


def run_main(main):
    """Run ``main()``; bad input (config, flags, checkpoint, USD stage, recording) prints one clear line and
    exits with status 2."""
    try:
        return main()
    except user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
