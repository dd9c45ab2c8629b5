"""Write one scenario JSON per paper case, ready for ``phri simulate``.

The scenarios are built by :func:`controller.reproduce.paper_scenarios` (the very ones
``phri reproduce`` runs with each paper's method): ilc-prescribed-force §IV-A and §IV-B cases 1–2
(``paper-ilc``), dmp-trajectory-learning §III-A cases a–d (``paper-dmp``, with the
demonstrations embedded as ``demonstration_data``). Change ``learner.method`` to ``best``,
``p2p-ilc`` or ``fixed-impedance`` to run another learner on the same patient.

Run: ``python examples/write_paper_scenarios.py [DIR]`` (default: ``examples/scenarios``), then
``phri simulate examples/scenarios/ilc_case1.json --out /tmp/case1``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from controller.reproduce import paper_scenarios

DEFAULT_DIR = Path(__file__).resolve().parent / "scenarios"


def main(out: Path | str = DEFAULT_DIR) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, scenario in paper_scenarios().items():
        path = out / f"{name}.json"
        path.write_text(json.dumps(scenario, indent=1) + "\n")
        paths.append(path)
        print(f"{path}: {scenario['name']}")
    return paths


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else DEFAULT_DIR)
