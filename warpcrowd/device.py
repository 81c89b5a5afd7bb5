"""Device selection: CUDA when available, else CPU; ``--device`` overrides. One code path on both."""

from __future__ import annotations

import re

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
