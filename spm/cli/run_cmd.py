"""``spm run WORKFLOW``: validate, then execute on a backend, writing the run record."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from spm.backend import OpensWindow
from spm.cli.common import print_json, report_workflow_error
from spm.diagnostics import WorkflowError
from spm.handover import HandOvers
from spm.validate import validate_file


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="validate a workflow, then execute it on a backend")
    p.add_argument("workflow")
    p.add_argument("--backend", help="override setup.backend")
    p.add_argument("--out", type=Path, help="run record folder (default runs/<timestamp>-<procedure id>)")
    p.add_argument("--seed", type=int, help="seed for simulated noise and scenes")
    confirm = p.add_mutually_exclusive_group()
    confirm.add_argument(
        "--yes", dest="confirm", action="store_const", const=False,
        help="do not ask the operator to confirm surgeon hand-overs: each is logged as done. A backend that drives "
        "real hardware (dvrk, also against spm dvrk-sim) asks at every hand-over without it; simulators never ask",
    )
    confirm.add_argument("--ask", dest="confirm", action="store_const", const=True, help="ask the operator to confirm every surgeon hand-over, also on a simulator")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--gui", action="store_true", help="open the backend's window (a backend plugin that has one, e.g. pybullet; needs a display)")
    p.set_defaults(func=run)


class Progress:
    """One line per subtask as it starts and ends."""

    def __init__(self, stream=sys.stdout):
        self.stream = stream

    def __call__(self, event: dict) -> None:
        kind = event["type"]
        t = event.get("t_sim_s") or 0.0
        if kind == "phase_start":
            self._line(t, f"phase {event['phase']}")
        elif kind == "subtask_start":
            self._line(t, f"  {event['subtask']} ({event['subtask_type']} on {event['arm']}) ...")
        elif kind == "hand_over":
            self._line(t, f"  {event['subtask']}: hand-over to the surgeon: {event['name']}")
        elif kind == "subtask_end":
            reason = f": {event['reason']}" if event.get("reason") and event["status"] != "succeeded" else ""
            dur = f" in {event['duration_s']:.1f} s" if event.get("duration_s") else ""
            self._line(t, f"  {event['subtask']} {event['status']}{dur}{reason}")
        elif kind == "iteration":
            target = event.get("target") or {}
            px = target.get("px")
            where = f" at {px[0]:.0f},{px[1]:.0f} px" if px else ""
            exposure = event.get("exposure_fraction")
            shown = f", exposure {exposure:.0%}" if exposure is not None else ""
            self._line(t, f"    {event['subtask']} iteration {event['iteration'] + 1}{where}{shown}")
        elif kind == "safe_stop" and not event.get("already_safe"):
            self._line(t, f"  safe stop {event['arm']}: {event['reason']}")

    def _line(self, t: float, text: str) -> None:
        self.stream.write(f"[{t:8.2f} s] {text}\n")
        self.stream.flush()


def _ask(sub) -> bool:
    if not sys.stdin.isatty():
        print(f"spm: hand-over '{sub.id}' needs the operator's confirmation and there is no terminal to ask on: "
              "run spm run in a terminal, or give --yes to skip the confirmations", file=sys.stderr)
        return False
    try:
        answer = input(f"Surgeon: {sub.spec.name or sub.id}. Done? [y/N] ")
    except EOFError:
        return False
    return answer.strip().lower() in ("y", "yes")


def _sigterm(signum, frame):
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    try:
        wf = validate_file(args.workflow, backend=args.backend)
    except WorkflowError as exc:
        return report_workflow_error(exc, args.json)
    plugin = wf.registry.backend(wf.backend)
    if args.gui:
        if not isinstance(plugin, OpensWindow):
            print(f"spm: error: --gui: backend '{wf.backend}' has no window", file=sys.stderr)
            return 2
        wf.backend_options = plugin.with_window(wf.backend_options)
    out = args.out or Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{wf.procedure.id}"
    if out.exists() and any(out.iterdir()):
        print(f"spm: error: {out} already holds files; choose another --out", file=sys.stderr)
        return 2
    from spm.engine import Engine

    listeners = [] if (args.quiet or args.json) else [Progress()]
    previous = signal.signal(signal.SIGTERM, _sigterm)
    # Ctrl-C must always stop the robot safely, even when the shell that started us ignores SIGINT
    # (a background job of a non-interactive shell inherits SIGINT ignored)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    report = None
    try:
        try:
            hand_overs = HandOvers.for_backend(plugin, operator=args.confirm)
            result = Engine(wf, out, seed=args.seed, hand_overs=hand_overs, confirm=_ask, listeners=listeners).run()
        finally:
            report = write_report(out)  # after every run that left a record, whatever happened
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
    if args.json:
        import json

        print_json(json.loads((out / "summary.json").read_text()))
    elif not args.quiet:
        print(f"{result.status}" + (f": {result.reason}" if result.reason else "") + f"; run record in {out}")
        if report is not None:
            print(f"report: {report}")
    elif result.status != "succeeded":
        print(f"{result.status}: {result.reason}", file=sys.stderr)
    return result.exit_code


def write_report(out: Path) -> Path | None:
    """``OUT/report.html``; a failure (or Ctrl-C while it is built) is a warning that says how to
    build it later (``spm report OUT``), never the exit code: the run record is complete by then."""
    if not (out / "events.jsonl").is_file():
        return None
    later = f"the run record in {out} is complete: build the report later with `spm report {out}`"
    try:
        from spm.report import build_report

        return build_report(out, on_warning=lambda message: print(f"spm: warning: report: {message}", file=sys.stderr))
    except KeyboardInterrupt:
        print(f"spm: warning: interrupted while writing the run report; {later}", file=sys.stderr)
        return None
    except Exception as exc:  # noqa: BLE001 - the run's outcome stands
        print(f"spm: warning: the run report was not written: {type(exc).__name__}: {exc}; {later}", file=sys.stderr)
        return None
