"""``spm report DIR``: (re)build the self-contained HTML report of a run record folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from spm.cli.common import UsageError


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="build DIR/report.html from a run record folder (events.jsonl, summary.json, images)")
    p.add_argument("dir", type=Path, metavar="DIR", help="the run record folder (spm run --out)")
    p.add_argument("--open-path", action="store_true", help="print the report as an absolute file:// URI, ready to open in a browser")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from spm.report import ReportError, build_report

    try:
        path = build_report(args.dir, on_warning=lambda message: print(f"spm: warning: {message}", file=sys.stderr))
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    print(path.resolve().as_uri() if args.open_path else path)
    return 0
