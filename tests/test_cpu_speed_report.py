"""benchmarks/c3po_cpu_speed.py's report of interleaved repeats: each variant's median and its ratio to the
first variant's, an error row kept beside the others and never a crash."""

from __future__ import annotations

import importlib.util
import json
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _script():
    path = os.path.join(ROOT, "benchmarks", "c3po_cpu_speed.py")
    spec = importlib.util.spec_from_file_location("c3po_cpu_speed", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _row(variant: str, repeat: int, steps_per_s: float, ms: float) -> dict:
    v = _script().parse_variant(variant)
    return {**v, "variant": variant, "repeat": repeat, "env_steps_per_s": steps_per_s, "ms_per_update": ms,
            "device": "test CPU"}


def test_medians_over_interleaved_repeats_and_their_ratio_to_the_first_variant(tmp_path) -> None:
    script = _script()
    a, b, c = "env=maze", "env=maze,precision=bf16", "env=maze,ups=4"
    rows = [_row(a, 0, 100.0, 8.0), _row(b, 0, 150.0, 5.0), {**script.parse_variant(c), "variant": c, "repeat": 0,
                                                              "error": "boom"},
            _row(a, 1, 300.0, 6.0), _row(b, 1, 120.0, 4.0), _row(a, 2, 200.0, 7.0), _row(b, 2, 330.0, 3.0)]
    summary = script.medians(rows)
    assert [m["variant"] for m in summary] == [a, b, c]
    assert [m["runs"] for m in summary] == [3, 3, 0]
    assert summary[0]["env_steps_per_s"] == 200.0 and summary[1]["env_steps_per_s"] == 150.0
    assert summary[1]["ms_per_update"] == 4.0
    assert summary[0]["ratio"] == 1.0 and summary[1]["ratio"] == 0.75 and summary[2]["ratio"] is None
    script._report(rows, str(tmp_path), ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    md = open(tmp_path / "c3po_cpu_speed.md").read()
    assert "## Medians over the repeats" in md and "boom" in md
    assert json.load(open(tmp_path / "c3po_cpu_speed.json"))["medians"] == summary
    assert os.path.getsize(tmp_path / "c3po_cpu_speed.png") > 0
