"""The README's commands stay true: every ``python train/{run,eval,play,export}.py ...`` line of its "Using it"
block goes through that script's own argument parser and its ``--set`` overrides through the config validation
(nothing is simulated), and every repository path the block names exists. A flag renamed, a config field
removed or a shipped file moved fails here instead of in a newcomer's first command."""

import os
import re
import shlex

import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
SCRIPTS = ("run", "eval", "play", "export")


def _using_it_commands() -> list[str]:
    """The shell commands of the README's "Using it" section, continuation lines joined, comments dropped."""
    text = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    section = text.split("\n## Using it\n", 1)[1].split("\n## ", 1)[0]
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", section, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.strip()
            if line and not line.startswith("#"):
                commands.append(line)
    return commands


def _script_commands() -> list[tuple[str, list[str]]]:
    out = []
    for cmd in _using_it_commands():
        words = shlex.split(cmd, comments=True)
        if len(words) >= 2 and words[0] == "python" and words[1] in {f"train/{s}.py" for s in SCRIPTS}:
            out.append((words[1][len("train/"):-len(".py")], words[2:]))
    return out


def test_the_readme_block_is_found():
    """The parser below reads something: the block holds commands of every script (guards the test itself)."""
    scripts = {name for name, _ in _script_commands()}
    assert scripts == set(SCRIPTS)
    assert len(_script_commands()) >= 20


@pytest.mark.parametrize("name,argv", _script_commands(), ids=lambda v: v if isinstance(v, str) else " ".join(v)[:60])
def test_readme_command_parses_and_its_overrides_validate(name, argv):
    import importlib

    from warpcrowd.cli import apply_overrides, config_from_args
    from warpcrowd.config import WarpCrowdConfig

    module = importlib.import_module(f"train.{name}")
    args = module.parse(argv)                          # argparse: unknown or malformed flags exit here
    if name == "run":
        apply_overrides(config_from_args(args), args.set)  # the values train/run.py would train with
    elif getattr(args, "set", None):
        apply_overrides(WarpCrowdConfig(), args.set)   # eval/play apply them over the checkpoint's config
    paths = list(getattr(args, "checkpoint", None) or []) + [getattr(args, k, None) for k in ("init_from", "resume")]
    for path in filter(None, paths):
        if path.startswith(("checkpoints/", "benchmarks/")):   # shipped files (a user's logs/ are their own)
            assert os.path.exists(os.path.join(ROOT, path)), f"README names {path}, which is not in the repository"


def test_repository_paths_named_in_the_block_exist():
    """Every ``checkpoints/``, ``benchmarks/`` or ``docs/`` path in the block (other than outputs) is a real file."""
    missing = []
    for cmd in _using_it_commands():
        words = shlex.split(cmd, comments=True)
        for i, word in enumerate(words):
            if i > 0 and words[i - 1] in ("--out", "--log_dir", "--plots", "--usd", "--depth"):
                continue
            for path in re.findall(r"(?:checkpoints|benchmarks|docs)/[\w./-]+", word):
                if not os.path.exists(os.path.join(ROOT, path.rstrip("."))):
                    missing.append(path)
    assert not missing, f"the README's 'Using it' block names paths that do not exist: {missing}"
