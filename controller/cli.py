"""The numerical subcommands of ``phri``: ``simulate``, ``reproduce``, ``bench``.

``server.cli`` owns the entry point and calls :func:`register`; this module imports nothing heavy
until a command runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _cmd_simulate(args: argparse.Namespace) -> int:
    from controller.errors import ControllerError
    from controller.scenario import run

    try:
        scenario = json.loads(Path(args.scenario).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        print(f"phri simulate: cannot read {args.scenario}: {exc}", file=sys.stderr)
        return 2
    try:
        summary = run(scenario)
    except ControllerError as exc:
        print(f"phri simulate: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    last = summary["iterations"][-1]
    print(f"{summary['method']}: {len(summary['iterations'])} iterations, final true force error "
          f"{last['true_force_error_rms_n']:.4f} N RMS; estimates {summary['estimates']}; wrote {out / 'summary.json'}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from controller.reproduce import main as reproduce_main

    return reproduce_main(out=Path(args.out), quick=args.quick)


def _cmd_bench(args: argparse.Namespace) -> int:
    from benchmarks.bench_core import main as bench_main

    return bench_main()


def register(subparsers: Any) -> None:
    """Add ``simulate``, ``reproduce`` and ``bench`` to an argparse subparsers object."""
    p = subparsers.add_parser("simulate", help="run one virtual-patient session headless")
    p.add_argument("scenario", help="scenario JSON file (fields: see README)")
    p.add_argument("--out", required=True, help="output directory for summary.json")
    p.set_defaults(func=_cmd_simulate)
    p = subparsers.add_parser("reproduce", help="reproduce both papers' simulation studies (figures + summary.json)")
    p.add_argument("--out", required=True)
    p.add_argument("--quick", action="store_true", help="fewer seeds in the robustness study")
    p.set_defaults(func=_cmd_reproduce)
    p = subparsers.add_parser("bench", help="print the numerical core's performance figures")
    p.set_defaults(func=_cmd_bench)
