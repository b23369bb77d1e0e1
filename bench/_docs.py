"""Write what a benchmark printed into its own section of ``docs/benchmarks.md``.

Each benchmark script owns one section of the page, between two markers::

    <!-- bench:NAME begin: written by bench/SCRIPT.py, do not edit by hand -->
    ...
    <!-- bench:NAME end -->

``BenchSection`` copies everything the script writes to ``sys.stderr`` while it is active (its
tables and verdicts; it still reaches the terminal) and, when the block ends without an
exception, replaces that section with the copy, headed by the conditions of the run: when (UTC),
the commit, the command, Python and the platform, the CPU count, the 1-minute load average before
and after, and the wall time of the run (s). Lines written with ``progress()`` reach the terminal
only. The page is rewritten whole (a temporary file renamed over it), so an interrupted run
leaves the previous page in place.

Standard library only: ``bench/validate.py`` imports this without pulling OpenCV in.
"""

from __future__ import annotations

import argparse
import datetime as dt
import io
import os
import platform
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import TextIO

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS_MD = ROOT / "docs" / "benchmarks.md"


class SectionError(ValueError):
    """The page has no usable section for a benchmark (markers missing, repeated or out of order)."""


def begin_marker(name: str) -> str:
    return f"<!-- bench:{name} begin"


def end_marker(name: str) -> str:
    return f"<!-- bench:{name} end -->"


def replace_section(page: str, name: str, body: str) -> str:
    """``page`` with the text between section ``name``'s two markers replaced by ``body``.

    The marker lines themselves are kept. Raises ``SectionError`` naming the section when either
    marker is missing or appears more than once, or when the end comes before the beginning."""
    begin_pattern = re.compile(rf"^{re.escape(begin_marker(name))}\b.*-->[ \t]*$", re.MULTILINE)
    end_pattern = re.compile(rf"^{re.escape(end_marker(name))}[ \t]*$", re.MULTILINE)
    begins, ends = list(begin_pattern.finditer(page)), list(end_pattern.finditer(page))
    if len(begins) != 1 or len(ends) != 1:
        raise SectionError(
            f"section {name!r}: expected one line starting {begin_marker(name)!r} and one line {end_marker(name)!r}, "
            f"found {len(begins)} and {len(ends)}"
        )
    begin, end = begins[0], ends[0]
    if end.start() < begin.end():
        raise SectionError(f"section {name!r}: its end marker comes before its begin marker")
    return page[: begin.end()] + "\n" + body.rstrip("\n") + "\n" + page[end.start():]


def write_section(path: Path, name: str, body: str) -> None:
    """Replace section ``name`` of the Markdown file ``path`` with ``body``, atomically."""
    page = path.read_text(encoding="utf-8")
    updated = replace_section(page, name, body)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            out.write(updated)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def commit_of(root: Path = ROOT) -> str:
    """The short commit of the checkout, ``+ local changes`` when the tree differs from it; ``unknown`` without git."""
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    if head.returncode != 0:
        return "unknown"
    return head.stdout.strip() + (" + local changes" if dirty.stdout.strip() else "")


def load_average() -> float | None:
    """The 1-minute load average, None where the platform has none."""
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def command_line(script: str, argv: list[str]) -> str:
    """The command as a reader would type it from the repository's root, without ``--docs FILE``
    (where the tables went is not part of what was measured)."""
    shown: list[str] = []
    skip_next = False
    for arg in argv:
        if skip_next:
            skip_next = False
        elif arg == "--docs":
            skip_next = True
        elif not arg.startswith("--docs="):
            shown.append(arg)
    return shlex.join(["python", f"bench/{script}", *shown])


def conditions(command: str, started_utc: dt.datetime, load_before: float | None, load_after: float | None, wall_s: float) -> str:
    """One paragraph: when, which commit, the command, the machine and its load, how long (s)."""
    def load(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.1f}"

    return (
        f"Run {started_utc:%Y-%m-%d %H:%M} UTC, commit {commit_of()}: `{command}`, {wall_s:.1f} s wall. "
        f"Python {platform.python_version()} on {platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average {load(load_before)} before and {load(load_after)} after (1 min)."
    )


def section_body(printed: str, header: str) -> str:
    """The Markdown written between the markers: the conditions, then the printed text verbatim."""
    fence = "````" if "```" in printed else "```"
    return f"{header}\n\n{fence}text\n{printed.strip(chr(10))}\n{fence}"


class _Tee(io.TextIOBase):
    """A text stream that writes through to ``target`` and keeps a copy."""

    def __init__(self, target: TextIO) -> None:
        self.target = target
        self.copy = io.StringIO()

    def write(self, text: str) -> int:
        self.copy.write(text)
        return self.target.write(text)

    def flush(self) -> None:
        self.target.flush()

    def isatty(self) -> bool:
        return self.target.isatty()

    def fileno(self) -> int:
        return self.target.fileno()


_terminal: TextIO | None = None


def progress(message: str) -> None:
    """Print ``message`` on the terminal's stderr only: not copied into the docs page."""
    print(message, file=_terminal or sys.stderr, flush=True)


def add_docs_arguments(parser: argparse.ArgumentParser) -> None:
    """``--docs FILE`` (default docs/benchmarks.md) and ``--no-docs``."""
    parser.add_argument("--docs", type=Path, default=BENCHMARKS_MD, metavar="FILE",
                        help="Markdown page whose section of this benchmark gets the printed tables (default: %(default)s)")
    parser.add_argument("--no-docs", action="store_true", help="print only; leave the docs page as it is")


class BenchSection:
    """Copy what is printed on stderr inside the ``with`` block into section ``name`` of ``docs``.

    ``enabled`` False (``--no-docs``, or ``--json-only`` where nothing is printed) makes it do
    nothing. The section is checked before the benchmark runs, so a page without the markers is
    reported at once, not after minutes of measuring; it is written only when the block ends
    without an exception."""

    def __init__(self, name: str, script: str, argv: list[str], docs: Path = BENCHMARKS_MD, enabled: bool = True) -> None:
        self.name, self.script, self.argv, self.docs, self.enabled = name, script, list(argv), Path(docs), enabled
        self._tee: _Tee | None = None

    def __enter__(self) -> BenchSection:
        global _terminal
        if not self.enabled:
            return self
        try:
            replace_section(self.docs.read_text(encoding="utf-8"), self.name, "")
        except OSError as exc:
            raise SystemExit(f"{self.docs}: cannot read it ({exc.strerror}); give --docs FILE or --no-docs") from None
        except SectionError as exc:
            raise SystemExit(f"{self.docs}: {exc}; give --docs FILE or --no-docs") from None
        self._started_utc = dt.datetime.now(dt.UTC)
        self._t0 = time.perf_counter()
        self._load_before = load_average()
        _terminal = sys.stderr
        self._tee = _Tee(sys.stderr)
        sys.stderr = self._tee
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        global _terminal
        if self._tee is None:
            return
        sys.stderr.flush()
        sys.stderr = self._tee.target
        _terminal = None
        printed, self._tee = self._tee.copy.getvalue(), None
        if kind is not None or not printed.strip():
            return
        header = conditions(command_line(self.script, self.argv), self._started_utc, self._load_before, load_average(),
                            time.perf_counter() - self._t0)
        write_section(self.docs, self.name, section_body(printed, header))
        print(f"{self.docs}: section {self.name!r} written", file=sys.stderr)
