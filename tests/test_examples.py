"""``examples/``: every script runs, and the scenario files are what ``phri reproduce`` runs.

Oracles: the committed ``examples/scenarios/*.json`` equal :func:`controller.reproduce.paper_scenarios`
(regenerate with ``python examples/write_paper_scenarios.py``); each scenario runs through
``phri simulate`` / :func:`controller.scenario.run`; a fitted DMP reproduces its demonstrations and
reaches its goal.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from controller.reproduce import paper_scenarios
from controller.scenario import run

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCENARIOS = sorted((EXAMPLES / "scenarios").glob("*.json"))


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_example_has_a_docstring_and_main():
    scripts = sorted(EXAMPLES.glob("*.py"))
    assert len(scripts) >= 2
    for path in scripts:
        module = _load(path.stem)
        assert module.__doc__ and module.__doc__.strip(), path
        assert callable(getattr(module, "main", None)), path


def test_scenario_files_are_the_paper_scenarios(tmp_path):
    written = _load("write_paper_scenarios").main(tmp_path)
    assert sorted(p.name for p in written) == [p.name for p in SCENARIOS]
    expected = json.loads(json.dumps(paper_scenarios()))
    for path in SCENARIOS:
        assert json.loads(path.read_text()) == expected[path.stem], f"{path.name} is stale: run examples/write_paper_scenarios.py"


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_scenario_runs(path):
    scenario = json.loads(path.read_text())
    scenario["iterations"] = 2  # short: the full sessions run in phri reproduce
    summary = run(scenario, with_metrics=False)
    assert summary["method"] == scenario["learner"]["method"]
    assert [it["index"] for it in summary["iterations"]] == [1, 2]


def test_phri_simulate_runs_a_scenario_file(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "server.cli", "simulate", str(EXAMPLES / "scenarios" / "ilc_case1.json"),
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=300, cwd=EXAMPLES.parent)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["iterations"]) == 24  # 12 iterations of step 1, 12 of step 2


def test_run_scenario_example():
    summaries = _load("run_scenario").main()
    assert summaries["best"]["iterations"][-1]["true_force_error_rms_n"] <= 0.1
    assert summaries["paper-ilc"]["estimates"]["duration_s"] == pytest.approx(1.0, abs=0.01)


def test_fit_dmp_example():
    result = _load("fit_dmp").main()
    assert result["rms_error_m"] < 0.002  # within the demonstrations' 2 mm motor variability
    assert result["goal_gap_m"] < 0.002


def test_stiff_tempo_sweep_example():
    table = _load("stiff_tempo_sweep").main()
    cells = [c for row in table.values() for c in row]
    assert len(cells) == 24 and all(c.startswith("ok") for c in cells), table
