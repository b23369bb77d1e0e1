"""``spm run WORKFLOW``: validate, then execute on a backend, writing the run record."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from spm.backend import OpensWindow
from spm.cli.common import print_json, report_workflow_error
from spm.diagnostics import WorkflowError
from spm.plan.validate import validate_file
from spm.run import interrupts
from spm.run.handover import HandOvers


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
    p.add_argument("--console", action="store_true", help="serve the surgeon's console, a page for a browser: the live run, the operator's marks "
                   "(line: operator, grasp_point: operator), hand-over confirmations, pause, resume and stop (needs the console extra)")
    p.add_argument("--port", type=_port, default=0, help="the console's TCP port (default: any free one; the URL is printed)")
    p.add_argument("--console-host", default="127.0.0.1", help="the interface the console listens on (default 127.0.0.1, this machine only)")
    p.set_defaults(func=run)


class Progress:
    """One line per subtask as it starts and ends. A stream that cannot be written (a closed pipe,
    a full disk) silences it, never the run."""

    def __init__(self, stream=sys.stdout):
        self.stream = stream
        self.broken: OSError | None = None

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
        if self.broken is not None:
            return
        try:
            self.stream.write(f"[{t:8.2f} s] {text}\n")
            self.stream.flush()
        except OSError as exc:
            self.broken = exc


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
    refused = console_problem(args, wf)
    if refused:
        print(f"spm: error: {refused}", file=sys.stderr)
        return 2
    out = args.out or Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{wf.procedure.id}"
    problem = out_folder_problem(out)
    if problem:
        print(f"spm: error: --out {out}: {problem}", file=sys.stderr)
        return 2
    from spm.run.engine import EXIT_INTERRUPTED, Engine
    from spm.run.record import RecordError

    # SIGINT and SIGTERM are spm.cli.main's (spm.run.interrupts): the engine takes every arm through
    # its safe stop; a KeyboardInterrupt that leaves it came before the run started or as it ended
    listeners: list[Callable[[dict], None]] = [] if (args.quiet or args.json) else [Progress()]
    hand_overs, console, operator = HandOvers.for_backend(plugin, operator=args.confirm), None, None
    if args.console:
        console, operator, problem = start_console(args, out)
        if problem:
            print(f"spm: error: {problem}", file=sys.stderr)
            return 2
        listeners.append(console.on_event)
        hand_overs = HandOvers(True, "--console given: the operator confirms each hand-over on the console")
    engine = Engine(wf, out, seed=args.seed, hand_overs=hand_overs, confirm=_ask, listeners=listeners, operator=operator)
    try:
        result = engine.run()
    except RecordError as exc:  # the record could not even be opened: nothing ran
        print(f"spm: error: --out {out}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if engine.result is None:
            raise  # before the run started: nothing moved
        result = engine.result  # as the run ended: its outcome, written in the summary, stands
    try:
        return after_the_run(result, out, args, EXIT_INTERRUPTED)
    finally:
        if console is not None:
            console.stop()


def after_the_run(result, out: Path, args: argparse.Namespace, exit_interrupted: int) -> int:
    """The report and what the operator is told; the run's exit code. A signal now (the first
    one: the run was not interrupted) cuts this short, never the outcome."""
    try:
        report = write_report(out) if result.record_problem is None and _record_is_whole(out) else None
        if result.record_problem is not None:
            tell_record_problem(result, out)
        if args.json:
            print_json(result.summary)
        elif not args.quiet:
            print(f"{result.status}" + (f": {result.reason}" if result.reason else "") + f"; run record in {out}")
            if report is not None:
                print(f"report: {report}")
        elif result.status != "succeeded":
            print(f"{result.status}: {result.reason}", file=sys.stderr)
        if result.exit_code == exit_interrupted:
            print(f"spm: {interrupts.describe()}", file=sys.stderr)
    except KeyboardInterrupt:
        print(f"spm: warning: {interrupts.describe()} after the run ended: its outcome stands ({result.status}, run record in {out})", file=sys.stderr)
    return result.exit_code


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not a TCP port (0-65535; 0: any free one)")
    return port


def console_problem(args: argparse.Namespace, wf) -> str | None:
    """Why this run cannot go ahead as asked: a console given --yes (a console is for a human),
    or marks the operator must give (``operator`` params) and no console to give them on."""
    from spm.console.operator import marks_needed

    if args.console and args.confirm is False:
        return "--console with --yes: the console is for a human who confirms each hand-over; give one or the other"
    needed = marks_needed(wf)
    if needed and not args.console:
        names = ", ".join(f"{sub}.params.{param}" for sub, param in needed)
        return f"{wf.path}: {names} set to 'operator': the operator marks them at run time on the console: run with --console"
    return None


def start_console(args: argparse.Namespace, out: Path):
    """``(server, operator, problem)``: the console served (stopped when the process ends), its
    URL printed on stdout for the operator to open, or why it cannot be."""
    from spm.console.operator import Operator

    try:
        from spm.console.server import ConsoleServer
    except ImportError as exc:
        return None, None, f"--console needs the console extra (pip install 'spm-automation[console]'): {exc}"
    operator = Operator()
    server = ConsoleServer(operator, out, host=args.console_host, port=args.port)
    try:
        url = server.start()
    except OSError as exc:
        return None, None, f"--console: cannot listen on {args.console_host}:{args.port}: {exc}"
    if args.console_host not in ("127.0.0.1", "localhost", "::1"):
        print(f"spm: WARNING: the console listens on {args.console_host}, not only on this machine: anyone who reaches it "
              "with the URL's token commands the robot", file=sys.stderr)
    print(f"console: {url}", flush=True)
    return server, operator, None


def out_folder_problem(out: Path) -> str | None:
    """Why ``out`` cannot be the run record's folder (None: it can, and now exists, empty)."""
    try:
        if out.exists() and not out.is_dir():
            return "exists and is not a folder (a run record is a folder of files)"
        if out.is_dir() and any(out.iterdir()):
            return "already holds files; choose another --out"
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"cannot create the run record folder: {exc.strerror or exc}"
    return None


def _record_is_whole(out: Path) -> bool:
    """``events.jsonl`` and ``summary.json`` both written (the report is built from them)."""
    return (out / "events.jsonl").is_file() and (out / "summary.json").is_file()


def tell_record_problem(result, out: Path) -> None:
    """On stderr: what of the record is missing and why, and where each arm ended as the backend
    measures it (the record cannot say it)."""
    record = result.summary.get("record", {})
    lost = record.get("events_not_written", 0)
    missing = [f"{lost} later event{'s' if lost != 1 else ''}"] if lost else []
    if not (out / "summary.json").is_file():
        missing.append("summary.json")
    what = f"; not written: {' and '.join(missing)}" if missing else ""
    print(f"spm: error: the run record in {out} is incomplete: {record.get('problem', result.record_problem)}{what}", file=sys.stderr)
    if result.arms:
        arms = "; ".join(f"{name} {where}" for name, where in result.arms.items())
        print(f"spm: after the safe stop, as the backend measures them: {arms}", file=sys.stderr)
    print(f"spm: no report: `spm report {out}` builds one from what was written", file=sys.stderr)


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
