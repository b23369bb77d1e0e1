"""The project's own fuzz campaign: hostile workflows, command lines and run records, and what
counts as a finding.

Generators are Hypothesis strategies, so the same cases drive the bounded suite in the tests
(``tests/test_fuzz.py``) and the long campaign (``make fuzz``, ``bench/fuzz.py``). Every case runs
the real ``spm`` command in-process (:func:`spm.cli.main.main`) and is judged by :func:`judge`:

- an **internal error** (exit 3, or a Python traceback in the output) is a finding;
- a case slower than :data:`HANG_S` is a **hang**;
- a validation error **without a real line** (line < 1 or past the end of its file) is a finding;
- a workflow that **validates but fails on the dry run** with no fault injected is a finding: a
  plan that validates must not fail at run time for a reason validation could have seen.

A bad input answered with exit 2 and a message is the expected outcome, not a finding.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from hypothesis import strategies as st

HANG_S = 5.0
"""A case that takes longer than this (s) is a hang."""

HOSTILE_SCALARS = [
    ".nan", ".inf", "-.inf", "1e308", "-1e308", "1e-300", "0", "-0", "-1", "4" * 400, "0x_", "._", "''", "~",
    "true", "no", "[]", "{}", "[1, 2]", "!!int forty", "!!float abc", "!!bool maybe", "!!binary AAAA", "&a 1", "*a",
    "\"\\x1b[31m\"", "\"\\u0000\"", "'" + "x" * 5000 + "'", "[[[[[[[[1]]]]]]]]", "{a: {b: {c: 1}}}", "!!python/object:os.system x",
]
"""Values a hostile user writes where a number, a name or a list belongs."""


@dataclass
class Outcome:
    """What one case did."""

    code: int
    out: str
    seconds: float
    findings: list[str] = field(default_factory=list)
    ran: bool = False
    """The workflow validated and was run on the dry run (:func:`run_if_valid`)."""


def run_cli(argv: list[str]) -> tuple[int, str, float]:
    """``spm ARGV`` in this process: its exit code, stdout + stderr, and its duration (s)."""
    from spm.cli.main import main

    buffer = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buffer), contextlib.redirect_stderr(buffer):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's own usage errors
            code = exc.code if isinstance(exc.code, int) else 2
    return code, buffer.getvalue(), time.perf_counter() - t0


def warm_up() -> None:
    """Load the plugins and import what validation imports once, so that the first case's time
    measures the case and not the process's start-up."""
    run_cli(["validate", "--help"])
    run_cli(["plugins"])


def judge(code: int, out: str, seconds: float) -> list[str]:
    """The findings of one command's outcome (empty: the command behaved)."""
    found = []
    if code == 3 or "internal error" in out:
        found.append(f"internal error (exit {code}): {out.strip()[-300:]}")
    if "Traceback (most recent call last)" in out:
        found.append("a Python traceback reached the user")
    if code not in (0, 1, 2, 3, 130):
        found.append(f"unexpected exit code {code}")
    if code == 2 and not out.strip():
        found.append("exit 2 without a message")
    if seconds > HANG_S:
        found.append(f"took {seconds:.1f} s (over {HANG_S:g} s)")
    return found


def _lines_of(path: Path) -> int:
    """Lines of a file as YAML counts them (``\\r\\n``, ``\\r``, ``\\n``, NEL, LS and PS break lines)."""
    import re

    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError:
        return 1
    return len(re.findall("\r\n|[\r\n\x85\u2028\u2029]", text)) + 1


def lineless_errors(report: dict, lines: dict[str, int]) -> list[str]:
    """Validation errors of ``spm validate --json`` output that point at no real line."""
    bad = []
    for error in report.get("errors", []):
        line, file = error.get("line"), error.get("file")
        limit = lines.get(file, 10**9) if file else 10**9
        if not isinstance(line, int) or line < 1 or line > limit:
            bad.append(f"error without a real line ({file}:{line}): {error.get('message', '')[:160]}")
    return bad


def validate_text(text: str, folder: Path, name: str = "fuzz.yaml") -> Outcome:
    """Write ``text`` as a workflow in ``folder`` and validate it with ``spm validate --json``."""
    path = folder / name
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    code, out, seconds = run_cli(["validate", str(path), "--json"])
    outcome = Outcome(code, out, seconds, judge(code, out, seconds))
    if code == 2:
        try:
            report = json.loads(out[out.index("{"):])
        except ValueError:
            outcome.findings.append(f"exit 2 without the JSON report: {out.strip()[:200]}")
        else:
            outcome.findings += lineless_errors(report, {str(path): _lines_of(path)})
    return outcome


def run_if_valid(text: str, folder: Path) -> Outcome:
    """Validate ``text``; if it is valid, run it on the dry run (no faults in it): it must succeed."""
    outcome = validate_text(text, folder)
    if outcome.code != 0 or outcome.findings:
        return outcome
    out_dir = Path(tempfile.mkdtemp(prefix="run-", dir=folder))
    code, out, seconds = run_cli(["run", str(folder / "fuzz.yaml"), "--out", str(out_dir / "r"), "-q", "--seed", "1"])
    found = judge(code, out, seconds + outcome.seconds)
    if code != 0:
        found.append(f"validated, then the dry run ended with exit {code}: {out.strip()[-300:]}")
    return Outcome(code, out, seconds, found, ran=True)


# --------------------------------------------------------------------------- workflows


def mutated(base: str) -> st.SearchStrategy[str]:
    """``base`` (a workflow's text) with one to three hostile edits."""
    lines = base.splitlines()

    @st.composite
    def edit(draw) -> str:
        out = list(lines)
        for _ in range(draw(st.integers(1, 3))):
            if not out:
                break
            i = draw(st.integers(0, len(out) - 1))
            kind = draw(st.sampled_from(["value", "delete", "duplicate", "indent", "dedent", "truncate", "insert", "swap"]))
            line = out[i]
            if kind == "value" and ":" in line:
                key = line.split(":", 1)[0]
                out[i] = f"{key}: {draw(st.sampled_from(HOSTILE_SCALARS))}"
            elif kind == "delete":
                del out[i]
            elif kind == "duplicate":
                out.insert(i, line)
            elif kind == "indent":
                out[i] = "  " + line
            elif kind == "dedent":
                out[i] = line[2:] if line.startswith("  ") else line
            elif kind == "truncate":
                out[i] = line[: draw(st.integers(0, max(len(line) - 1, 0)))]
            elif kind == "insert":
                out.insert(i, draw(st.text(max_size=40)))
            elif kind == "swap" and len(out) > 1:
                j = draw(st.integers(0, len(out) - 1))
                out[i], out[j] = out[j], out[i]
        return "\n".join(out) + draw(st.sampled_from(["\n", ""]))

    return edit()


def _yaml_values() -> st.SearchStrategy:
    scalars = st.one_of(
        st.none(), st.booleans(), st.integers(-(10**30), 10**30), st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=30),
    )
    return st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=4), max_leaves=20)


def random_documents() -> st.SearchStrategy[str]:
    """YAML documents of random structure, some with spm's top-level keys, and raw random text."""
    import yaml

    structured = st.fixed_dictionaries(
        {"spm": st.sampled_from([1, 1.0, True, "1", 2, None])},
        optional={"procedure": _yaml_values(), "setup": _yaml_values()},
    ).map(lambda d: yaml.safe_dump(d, allow_unicode=True))
    return st.one_of(structured, _yaml_values().map(lambda v: yaml.safe_dump(v, allow_unicode=True)), st.text(max_size=300))


SMALL_RUN = """spm: 1
procedure:
  id: fuzz
  phases:
    - id: p
      subtasks:
        - id: probe
          type: sequence
          arm: psm1
          primitives:
            - move_to: {position_mm: [10, -5, -110], speed_mm_s: 20}
            - open_jaw: {angle_deg: 40}
            - close_jaw: {}
            - move_relative: {offset_mm: [0, 5, -3], speed_mm_s: 5}
            - retreat: {speed_mm_s: 20}
setup:
  backend: dry-run
  arms:
    psm1:
      workspace: {yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [25, 200]}
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}
      safe_stop: {jaw: close, withdraw_mm: 5, retreat: true, speed_mm_s: 10}
"""
"""A fault-free dry-run workflow small enough to run after every mutation that still validates."""


# --------------------------------------------------------------------------- command lines


def command_lines(commands: tuple[str, ...], files: list[str]) -> st.SearchStrategy[list[str]]:
    """Command lines for ``commands``, built from each command's own argparse definition: every
    option may appear with a hostile value (numbers, paths to files of the wrong kind, text)."""
    import argparse

    from spm.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # argparse has no public accessor
    values = st.sampled_from(
        ["nan", "inf", "-inf", "-1", "0", "1e300", "1e-300", "99999999999x6", "3x", "x", "", "1,2", "nan,1", "9" * 40]
        + files
    )

    def arguments(draw, cmd) -> list[str]:
        argv: list[str] = []
        for action in cmd._actions:
            if isinstance(action, type(sub)):  # a command with commands of its own (spm calibrate ...)
                name = draw(st.sampled_from(sorted(action.choices)))
                return argv + [name] + arguments(draw, action.choices[name])
            if not action.option_strings:
                argv.append(draw(values))
                continue
            if action.dest == "help" or not draw(st.booleans()):
                continue
            argv.append(action.option_strings[-1])
            if action.nargs != 0:
                argv.append(draw(values))
        return argv

    @st.composite
    def line(draw) -> list[str]:
        name = draw(st.sampled_from(commands))
        return [name] + arguments(draw, sub.choices[name])

    return line()


def hostile_files(folder: Path) -> list[str]:
    """Paths of the wrong kind for every file argument: missing, a folder, a device, binary data,
    an image, text, an empty file, a file in a missing folder."""
    import numpy as np

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "binary.bin").write_bytes(bytes(range(256)) * 8)
    (folder / "text.txt").write_text("left,right\n1,2\n")
    (folder / "empty.yaml").write_text("")
    (folder / "latin1.csv").write_bytes("x_mm;y_mm\n1,5;\xe9\n".encode("latin-1"))
    (folder / "a_folder").mkdir(exist_ok=True)
    import cv2

    image = (np.random.default_rng(0).random((48, 64, 3)) * 255).astype(np.uint8)
    cv2.imwrite(str(folder / "noise.png"), image)
    names = ["binary.bin", "text.txt", "empty.yaml", "latin1.csv", "a_folder", "noise.png", "missing.png", "no/such/dir/out.png", "out.xyz"]
    return [str(folder / n) for n in names] + ["/dev/null"]


def mutated_records(events_text: str) -> st.SearchStrategy[str]:
    """A run record's ``events.jsonl`` with hostile edits: fields of the wrong type, NaN, torn lines."""
    lines = events_text.splitlines()

    @st.composite
    def edit(draw) -> str:
        out = list(lines)
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(out) - 1))
            kind = draw(st.sampled_from(["field", "tear", "delete", "garbage", "nan"]))
            if kind == "field":
                try:
                    event = json.loads(out[i])
                except ValueError:
                    continue
                key = draw(st.sampled_from(sorted(event)))
                event[key] = draw(st.sampled_from(["x", None, -1, 1e308, [], {}, "<script>", True]))
                out[i] = json.dumps(event)
            elif kind == "tear":
                out[i] = out[i][: draw(st.integers(0, len(out[i])))]
            elif kind == "delete":
                del out[i]
            elif kind == "garbage":
                out.insert(i, draw(st.text(max_size=60)))
            elif kind == "nan":
                out[i] = out[i].replace('"duration_s": ', '"duration_s": NaN, "x": ', 1)
            if not out:
                out = [""]
        return "\n".join(out) + "\n"

    return edit()
