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
