"""Shared by the USD tests: a copy of a stage with an edit applied (import after ``pytest.importorskip("pxr")``)."""

from pathlib import Path

from pxr import Usd


def edited_stage(src: Path, dst: Path, edit) -> Path:
    """A copy of ``src`` at ``dst`` with ``edit(stage)`` applied (the source file stays untouched)."""
    dst.write_bytes(src.read_bytes())
    stage = Usd.Stage.Open(str(dst))
    edit(stage)
    stage.GetRootLayer().Save()
    return dst
