"""Device selection: CUDA when available, else CPU; ``--device`` overrides. One code path on both.

Also what a committed result records of where it ran: the machine (``machine_info``), the numerics of its CPU
kernels (``numerics_info``) and the code (``code_state``, ``code_digest``)."""

from __future__ import annotations

import hashlib
import os
import re
import subprocess

_DEVICE_RE = re.compile(r"^(cpu|cuda(:\d+)?)$")


def check_device_name(name: str) -> None:
    from warpcrowd.config import ConfigError

    if not isinstance(name, str) or not _DEVICE_RE.match(name):
        raise ConfigError(f"device={name!r} is unknown; allowed 'cpu', 'cuda' or 'cuda:N'")


def resolve_device(name: str | None = None) -> str:
    """Return a Warp/torch device string. ``None`` picks ``cuda:0`` when a GPU is usable, else ``cpu``."""
    import warp as wp

    from warpcrowd.config import ConfigError

    if name is None:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    check_device_name(name)
    if name.startswith("cuda"):
        if not wp.is_cuda_available():
            raise ConfigError(f"device={name!r} was asked for but no CUDA device is available; use 'cpu'")
        if name == "cuda":
            name = "cuda:0"
        idx = int(name.split(":")[1])
        if idx >= wp.get_cuda_device_count():
            raise ConfigError(f"device={name!r}: only {wp.get_cuda_device_count()} CUDA device(s) present")
    return name


def machine_info(device: str | None = None) -> tuple[str, str]:
    """(card, driver) for result files: the GPU's name and driver for a CUDA device (default: the GPU if one
    is usable), else ``"CPU: <model> (<n> cores)"`` and ``"n/a"``."""
    import os
    import platform
    import subprocess

    import torch

    if (device is None and torch.cuda.is_available()) or (device or "").startswith("cuda"):
        idx = int(device.split(":")[1]) if device and ":" in device else 0
        try:
            drv = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                                 capture_output=True, text=True, timeout=10).stdout.strip().splitlines()[0]
        except Exception:  # noqa: BLE001 - a missing nvidia-smi must not fail a run that is already done
            drv = "unknown"
        return torch.cuda.get_device_name(idx), drv
    cpu = _cpuinfo_first_block().get("model name") or platform.processor() or platform.machine()
    return f"CPU: {cpu} ({os.cpu_count()} cores)", "n/a"


def numerics_info() -> dict:
    """What decides a CPU run's floating-point results beyond the code and the seed, for result files.

    The same command on the same kind of CPU repeats bit for bit; on another CPU torch dispatches its
    convolutions and matrix products to other vector kernels (``torch.backends.cpu.get_cpu_capability``:
    AVX512, AVX2, ...), which sum in another order, and the crowd grows the last-bit differences into other
    trial outcomes (README, "What is deterministic"). Warp's CPU kernels gave identical results with
    ``-march=native`` and a generic target on the one machine compared, so their flags are recorded too."""
    import torch
    import warp as wp

    return {"cpu": machine_info("cpu")[0], "cpu_id": cpu_id(),
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "torch_num_threads": torch.get_num_threads(), "warp_cpu_compiler_flags": wp.config.cpu_compiler_flags}


def cpu_id(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The CPU's vendor, family and model from /proc/cpuinfo (``"AuthenticAMD family 26 model 2"``), or
    ``platform.machine()`` where there is none. The model name alone does not tell CPUs apart: VMs report
    "AMD EPYC" for a Zen 3 with AVX2 and a Zen 5 with AVX-512 alike, and the two give other results."""
    import platform

    fields = _cpuinfo_first_block(cpuinfo)
    if "vendor_id" not in fields:
        return platform.machine()
    return f"{fields['vendor_id']} family {fields.get('cpu family', '?')} model {fields.get('model', '?')}"


def _cpuinfo_first_block(cpuinfo: str = "/proc/cpuinfo") -> dict:
    """The first processor's "key: value" lines of /proc/cpuinfo (empty where there is none)."""
    fields = {}
    try:
        with open(cpuinfo) as f:
            for line in f:
                if not line.strip():
                    break                                     # the first processor's block is enough
                key, _, value = line.partition(":")
                fields[key.strip()] = value.strip()
    except OSError:
        pass
    return fields


CODE_DIRS = ("warpcrowd", "kernels", "scenes_usd", "train")   # what a result of this repository depends on


def code_digest(root: str | None = None) -> str:
    """sha256 of the code a result depends on, read from disk: every ``.py`` file under CODE_DIRS (sorted by its
    path relative to ``root``, default this checkout; each as ``path NUL content NUL``). Unlike ``code_state`` it
    needs no git: a lent card's copy of ``.git`` can be older than the files it runs (benchmarks/README.md), and the digest
    still names the code. To find a digest's commit, check the commit out and compare ``code_digest()``."""
    root = root or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    paths = []
    for top in CODE_DIRS:
        for dirpath, dirnames, filenames in os.walk(os.path.join(root, top)):
            dirnames[:] = [d for d in dirnames if d != "__pycache__"]
            paths += [os.path.relpath(os.path.join(dirpath, f), root).replace(os.sep, "/")
                      for f in filenames if f.endswith(".py")]
    h = hashlib.sha256()
    for rel in sorted(paths):                      # one order over all of CODE_DIRS, as ``git ls-files`` lists them
        with open(os.path.join(root, rel), "rb") as f:
            h.update(rel.encode() + b"\0" + f.read() + b"\0")
    return h.hexdigest()


def code_state() -> tuple[str | None, bool | None]:
    """(HEAD commit, whether the code differs from it: tracked changes under CODE_DIRS); (None, None) outside a
    git checkout. Read it when a run starts: a commit made while it runs is not the code it ran."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        diff = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", *CODE_DIRS], cwd=root,
                              capture_output=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None, None
    commit = head.stdout.strip() or None
    return commit, (diff.returncode != 0 if commit and diff.returncode in (0, 1) else None)
