"""Run one virtual-patient session headless and print what each iteration did.

The scenario is ilc-prescribed-force §IV-B case 2 (``examples/scenarios/ilc_case2.json``): a 1-D
H-MAN, a patient reaching 0.3 m in 1 s with a 100 N/m arm and 0.5 N of force-sensor noise, and a
resistive force ``5 sin(pi t / 2)`` N to deliver. ``paper-ilc`` first learns the movement duration
(12 force-free iterations), then the gain ``mu`` of ``x_r = mu f_d + x_h`` (12 more); the
project's ``best`` learner is run on the same patient for comparison.

Run: ``python examples/run_scenario.py`` (the same as ``phri simulate examples/scenarios/ilc_case2.json --out DIR``).
"""

from __future__ import annotations

import json
from pathlib import Path

from controller.scenario import run

SCENARIO = Path(__file__).resolve().parent / "scenarios" / "ilc_case2.json"


def main(path: Path | str = SCENARIO, methods: tuple[str, ...] = ("paper-ilc", "best")) -> dict[str, dict]:
    scenario = json.loads(Path(path).read_text())
    summaries = {}
    for method in methods:
        options = scenario["learner"]["options"] if method == scenario["learner"]["method"] else {}
        summary = run({**scenario, "learner": {"method": method, "options": options}}, with_metrics=False)
        summaries[method] = summary
        print(f"{method}: {summary['wall_s']:.2f} s wall, estimates {summary['estimates']}")
        for it in summary["iterations"]:
            print(f"  {it['index']:2d} {it['phase']:14s} true force error {it['true_force_error_rms_n']:7.4f} N RMS"
                  f"  (sensor {it['force_error_rms_n']:.3f} N)")
    return summaries


if __name__ == "__main__":
    main()
