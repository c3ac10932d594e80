"""experiments/phase_shift.py (paper Table 1 + chi-square tests) on a synthetic phase sweep."""
from __future__ import annotations

import importlib.util
import json
import os

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _module():
    spec = importlib.util.spec_from_file_location("phase_shift", os.path.join(ROOT, "experiments", "phase_shift.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(task, setting, sr, phases=(1, 10, 20, 30, 40, 50), n=200):
    sr = np.asarray(sr)
    return {"task": task, "setting": setting, "phases": list(phases), "sr": sr.tolist(), "episodes": n,
            "original": float(sr[-1]), "upper": float(sr.max()), "lower": float(sr.min()),
            "gap": float(sr.max() - sr.min()), "best_phase": int(phases[int(np.argmax(sr))]),
            "worst_phase": int(phases[int(np.argmin(sr))]),
            "gap_stats": {"held_out_gap": 0.1, "held_out_lo": 0.02, "held_out_hi": 0.2}}


def test_phase_shift_tables_and_outputs(tmp_path):
    mod = _module()
    sweep = {"args": {"horizon": 50}, "device_kind": "cpu", "phase_sweep": [
        _row("a", "clean", [0.1, 0.2, 0.6, 0.7, 0.3, 0.2]),   # strongly phase dependent
        _row("b", "clean", [0.5, 0.5, 0.5, 0.5, 0.5, 0.5]),   # flat: no evidence
        _row("a", "randomized", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),  # all failures: p = 1, no crash
    ]}
    tables = mod.phase_shift_tables(sweep)
    assert set(tables) == {"clean", "randomized"}
    clean = {t["task"]: t for t in tables["clean"]["tasks"]}
    assert clean["a"]["p_value"] < 1e-10 and clean["b"]["p_value"] > 0.99
    assert tables["clean"]["tasks_p_below_0.05"] == ["a"]
    assert abs(tables["clean"]["mean"]["gap"] - (0.6 + 0.0) / 2) < 1e-9
    assert tables["randomized"]["tasks"][0]["p_value"] == 1.0
    src = tmp_path / "sweep.json"
    src.write_text(json.dumps(sweep))
    results_md = tmp_path / "RESULTS.md"
    assert mod.main(["--sweep", str(src), "--json", str(tmp_path / "t.json"), "--md", str(tmp_path / "t.md"),
                     "--results-md", str(results_md)]) == 0
    md = (tmp_path / "t.md").read_text()
    assert "| SR, mean of 2 tasks |" in md and "**randomized**" in md
    section = results_md.read_text()
    assert "<!-- section: phase_shift -->" in section and "| SR, mean of 2 tasks |" in section
