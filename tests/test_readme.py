"""The command output shown in README.md and the docs pages is what the commands really print.

Every ```console block of the pages below is preceded by one of these comments:

``<!-- output checked by tests/test_readme.py -->``
    Each ``$ COMMAND`` line (continued by a trailing backslash) is run, in order, in one fresh
    folder that links ``.venv``, ``workflows``, ``docs`` and ``tests`` from the repository, with
    stdout and stderr merged as a terminal shows them. The lines after a command, up to the next
    ``$``, are its output. A line ``...`` stands for any number of lines; otherwise the output must
    match line by line from its first line to its last. Each command must exit 0, or N when its
    line carries a comment ``# exit N``.
``<!-- output checked by tests/test_readme.py: the first lines, then Ctrl-C -->``
    One command, whose first lines must be the block's; then it gets SIGINT and must exit 130.
``<!-- not run by tests/test_readme.py: REASON -->``
    Commands only: such a block may show no output.
``<!-- state machine checked by tests/test_readme.py: spm describe NAME, ... -->``
    A ```mermaid block whose transitions are those ``spm describe NAME`` prints, less the
    ``fail | abort | refuse`` edges into ``safe_stop`` (the safety tail every machine has).

What a reader accepts as the same is normalised on both sides: the timestamp in a run record's
default folder name (``runs/20261224-021500-...``) and the console's port and token. Everything
else, numbers included, must match: a drifted figure fails the test.

The relative links of the pages (files and ``#anchors``) must resolve as well.
"""

from __future__ import annotations

import os
import queue
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = ("README.md", "docs/benchmarks.md", "docs/perception.md", "docs/calibration.md", "docs/reliability.md",
         "docs/backends.md", "docs/console.md", "docs/campaigns.md")
"""The pages whose console blocks and links are checked (docs/plugins.md has its own test)."""

LINKED_IN = ("tests", "workflows", "docs")
CHECKED = "output checked by tests/test_readme.py"
CHECKED_PREFIX = "output checked by tests/test_readme.py: the first lines, then Ctrl-C"
NOT_RUN = "not run by tests/test_readme.py:"
MACHINE = "state machine checked by tests/test_readme.py: spm describe "
COMMAND_TIMEOUT_S = 300.0
PREFIX_TIMEOUT_S = 120.0

NORMALISE = (
    (re.compile(r"runs/\d{8}-\d{6}-"), "runs/<timestamp>-"),
    (re.compile(r"http://127\.0\.0\.1:\d+/\?token=\S+"), "http://127.0.0.1:<port>/?token=<token>"),
)


# ----------------------------------------------------------------------------------- parsing


@dataclass
class Block:
    """A fenced block of a page: its info string, its lines and the HTML comment just above it."""

    page: str
    line: int  # 1-based line of the opening fence
    info: str
    lines: list[str]
    marker: str | None

    @property
    def where(self) -> str:
        return f"{self.page}:{self.line}"


@dataclass
class Command:
    """One ``$`` command of a console block, as shown, and the output lines shown after it."""

    text: str
    expected: list[str] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        found = re.search(r"#.*\bexit (\d+)\b", self.text)
        return int(found.group(1)) if found else 0

    @property
    def argv(self) -> list[str]:
        return shlex.split(self.text, comments=True)


FENCE = re.compile(r"^(`{3,}|~{3,})(.*)$")
COMMENT = re.compile(r"^<!--\s*(.*?)\s*-->$")


def blocks_of(page: str) -> list[Block]:
    """The fenced blocks of ``page`` (a path relative to the repository), outermost fences only."""
    lines = (ROOT / page).read_text(encoding="utf-8").splitlines()
    found: list[Block] = []
    i = 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        fence, info = opening.group(1), opening.group(2).strip()
        j = i + 1
        while j < len(lines) and not (lines[j].startswith(fence[0] * len(fence)) and lines[j].strip(fence[0]) == ""):
            j += 1
        above = next((lines[k].strip() for k in range(i - 1, -1, -1) if lines[k].strip()), "")
        comment = COMMENT.match(above)
        found.append(Block(page, i + 1, info, lines[i + 1:j], comment.group(1) if comment else None))
        i = j + 1
    return found


def commands_of(block: Block) -> list[Command]:
    """The ``$`` commands of a console block with the output lines shown under each."""
    commands: list[Command] = []
    continuing = False
    for line in block.lines:
        if continuing:
            commands[-1].text += " " + line.strip().removesuffix("\\").rstrip()
            continuing = line.rstrip().endswith("\\")
        elif line.startswith("$ "):
            commands.append(Command(line[2:].removesuffix("\\").rstrip()))
            continuing = line.rstrip().endswith("\\")
        elif commands:
            commands[-1].expected.append(line.rstrip())
        else:
            raise AssertionError(f"{block.where}: output before the first $ command: {line!r}")
    return commands


def all_blocks() -> list[Block]:
    return [b for page in PAGES if (ROOT / page).exists() for b in blocks_of(page)]


def console_blocks(kind: str) -> list[Block]:
    """Console blocks whose marker is ``kind`` exactly (CHECKED, CHECKED_PREFIX) or starts with it (NOT_RUN)."""
    out = []
    for b in all_blocks():
        if b.info != "console" or b.marker is None:
            continue
        if b.marker == kind or (kind == NOT_RUN and b.marker.startswith(NOT_RUN)):
            out.append(b)
    return out


# ----------------------------------------------------------------------------------- comparing


def normalised(lines: list[str]) -> list[str]:
    out = []
    for line in lines:
        line = line.rstrip()
        for pattern, replacement in NORMALISE:
            line = pattern.sub(replacement, line)
        out.append(line)
    while out and not out[-1]:
        out.pop()
    return out


def matches(expected: list[str], actual: list[str]) -> bool:
    """``expected`` (with ``...`` lines standing for any lines) against the whole of ``actual``."""
    segments: list[list[str]] = [[]]
    for line in expected:
        if line == "...":
            segments.append([])
        else:
            segments[-1].append(line)
    first, *middle_and_last = segments
    if actual[: len(first)] != first:
        return False
    if not middle_and_last:
        return len(actual) == len(first)
    *middle, last = middle_and_last
    at = len(first)
    for segment in middle:
        at = find_segment(actual, segment, at)
        if at < 0:
            return False
        at += len(segment)
    return len(actual) - len(last) >= at and actual[len(actual) - len(last):] == last


def find_segment(lines: list[str], segment: list[str], start: int) -> int:
    """The first index >= start where ``segment`` occurs in ``lines`` as consecutive lines, or -1."""
    for i in range(start, len(lines) - len(segment) + 1):
        if lines[i:i + len(segment)] == segment:
            return i
    return -1


def mismatch(block: Block, command: Command, actual: list[str], code: int) -> str:
    return (f"{block.where}: `{command.text}` (exit {code}) no longer prints what the page shows.\n"
            f"--- shown ({len(command.expected)} lines)\n" + "\n".join(command.expected)
            + f"\n--- printed ({len(actual)} lines)\n" + "\n".join(actual))


# ----------------------------------------------------------------------------------- running


@pytest.fixture
def reader_folder(tmp_path: Path) -> Path:
    """A fresh folder laid out like the repository's root as a reader runs the commands there."""
    (tmp_path / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)
    for name in LINKED_IN:
        (tmp_path / name).symlink_to(ROOT / name, target_is_directory=True)
    return tmp_path


def reader_environment() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SPM_")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def run_command(command: Command, cwd: Path) -> tuple[int, list[str]]:
    proc = subprocess.run(command.argv, cwd=cwd, env=reader_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True, timeout=COMMAND_TIMEOUT_S)
    return proc.returncode, proc.stdout.splitlines()


def first_lines_then_interrupt(command: Command, cwd: Path, count: int) -> tuple[int, list[str]]:
    """Read ``count`` lines of the command's output (within PREFIX_TIMEOUT_S), then SIGINT it; its exit code and the lines."""
    proc = subprocess.Popen(command.argv, cwd=cwd, env=reader_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line.rstrip("\n"))
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    seen: list[str] = []
    deadline = time.monotonic() + PREFIX_TIMEOUT_S
    try:
        while len(seen) < count:
            try:
                line = lines.get(timeout=max(deadline - time.monotonic(), 0.01))
            except queue.Empty:
                break
            if line is None:
                break
            seen.append(line)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    return code, seen


def ids(blocks: list[Block]) -> list[str]:
    return [b.where for b in blocks]


# ----------------------------------------------------------------------------------- tests


def test_every_console_block_is_checked_or_says_why_not():
    known = (CHECKED, CHECKED_PREFIX)
    unmarked = [b.where for b in all_blocks()
                if b.info == "console" and not (b.marker in known or (b.marker or "").startswith(NOT_RUN))]
    assert not unmarked, f"console blocks without a marker of tests/test_readme.py: {unmarked}"
    assert len(console_blocks(CHECKED)) >= 5


@pytest.mark.parametrize("block", console_blocks(CHECKED), ids=ids(console_blocks(CHECKED)))
def test_shown_output_is_what_the_commands_print(block: Block, reader_folder: Path):
    commands = commands_of(block)
    assert commands, f"{block.where}: a checked block without a $ command"
    for command in commands:
        code, printed = run_command(command, reader_folder)
        actual = normalised(printed)
        assert code == command.exit_code, mismatch(block, command, actual, code)
        assert matches(normalised(command.expected), actual), mismatch(block, command, actual, code)


@pytest.mark.parametrize("block", console_blocks(CHECKED_PREFIX), ids=ids(console_blocks(CHECKED_PREFIX)))
def test_shown_first_lines_are_what_the_command_prints_before_ctrl_c(block: Block, reader_folder: Path):
    (command,) = commands_of(block)
    expected = normalised(command.expected)
    assert expected and "..." not in expected
    code, printed = first_lines_then_interrupt(command, reader_folder, len(expected))
    actual = normalised(printed)
    assert actual == expected, mismatch(block, command, actual, code)
    assert code == 130, f"{block.where}: `{command.text}` exited {code} on Ctrl-C, not 130"


@pytest.mark.parametrize("block", console_blocks(NOT_RUN), ids=ids(console_blocks(NOT_RUN)))
def test_blocks_that_are_not_run_show_no_output(block: Block):
    shown = [line for c in commands_of(block) for line in c.expected if line.strip()]
    assert not shown, f"{block.where}: shows output no test checks: {shown}"


def transitions(mermaid: list[str]) -> set[tuple[str, str, str]]:
    """(source, destination, label) of every ``A --> B: label`` line of a Mermaid state diagram."""
    edges = set()
    for line in mermaid:
        found = re.match(r"^\s*(\S+)\s+-->\s+(\S+?)(?::\s*(.*))?\s*$", line)
        if found:
            edges.add((found.group(1), found.group(2), (found.group(3) or "").strip()))
    return edges


def machine_blocks() -> list[Block]:
    return [b for b in all_blocks() if b.marker and b.marker.startswith(MACHINE)]


@pytest.mark.parametrize("block", machine_blocks(), ids=ids(machine_blocks()))
def test_drawn_state_machine_is_the_one_spm_describe_prints(block: Block):
    assert block.info == "mermaid", f"{block.where}: the marker must precede a mermaid block"
    name = block.marker.removeprefix(MACHINE).split(",")[0].strip()
    spm = Path(sys.prefix) / "bin" / "spm"
    printed = subprocess.run([str(spm), "describe", name], capture_output=True, text=True, timeout=120, env=reader_environment())
    assert printed.returncode == 0, printed.stderr
    described = printed.stdout.split("```mermaid", 1)[1].split("```", 1)[0].splitlines()
    safety_tail = {e for e in transitions(described) if e[1] == "safe_stop" and e[2] == "fail | abort | refuse"}
    drawn, expected = transitions(block.lines), transitions(described) - safety_tail
    assert drawn == expected, (f"{block.where}: the drawing of {name} differs from `spm describe {name}`:\n"
                               f"  not drawn: {sorted(expected - drawn)}\n  drawn but not in the machine: {sorted(drawn - expected)}")


# ----------------------------------------------------------------------------------- links


def anchor_of(heading: str) -> str:
    """GitHub's anchor for a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors_in(path: Path) -> set[str]:
    text = path.read_text(encoding="utf-8")
    text = re.sub(r"^(`{3,}).*?^\1", "", text, flags=re.MULTILINE | re.DOTALL)
    return {anchor_of(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.*?)\s*#*\s*$", text, flags=re.MULTILINE)}


def links_in(page: str) -> Iterator[tuple[int, str]]:
    text = (ROOT / page).read_text(encoding="utf-8")
    text = re.sub(r"^(`{3,}).*?^\1", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.MULTILINE | re.DOTALL)
    for number, line in enumerate(text.splitlines(), 1):
        for target in re.findall(r"\]\(([^)\s]+)\)", line) + re.findall(r'<img src="([^"]+)"', line):
            if not re.match(r"^[a-z]+:", target):
                yield number, target


def test_relative_links_and_anchors_resolve():
    broken = []
    for page in PAGES:
        if not (ROOT / page).exists():
            continue
        for number, target in links_in(page):
            path_part, _, anchor = target.partition("#")
            path = (ROOT / page).parent / path_part if path_part else ROOT / page
            if not path.exists():
                broken.append(f"{page}:{number}: {target} (no such file)")
            elif anchor and path.suffix == ".md" and anchor not in anchors_in(path):
                broken.append(f"{page}:{number}: {target} (no heading #{anchor} in {path.relative_to(ROOT)})")
    assert not broken, "broken links:\n" + "\n".join(broken)


# ----------------------------------------------------------------------------------- the matcher itself


@pytest.mark.parametrize(("expected", "actual", "ok"), [
    (["a", "b"], ["a", "b"], True),
    (["a", "b"], ["a", "b", "c"], False),
    (["a", "...", "c"], ["a", "b", "b", "c"], True),
    (["a", "...", "c"], ["a", "c"], True),
    (["a", "...", "c"], ["a", "c", "d"], False),
    (["...", "c"], ["x", "c"], True),
    (["a", "..."], ["a", "z"], True),
    (["a", "...", "b", "...", "d"], ["a", "x", "b", "y", "d"], True),
    (["a", "...", "b", "c", "...", "d"], ["a", "b", "x", "c", "d"], False),
    (["a", "...", "d", "d"], ["a", "d"], False),
])
def test_matcher_reads_ellipses_as_any_lines_and_nothing_else(expected, actual, ok):
    assert matches(expected, actual) is ok


def test_normalising_keeps_figures_and_drops_only_what_changes_per_run():
    shown = ["succeeded; run record in runs/20261224-021500-x", "console: http://127.0.0.1:41327/?token=Qk3v...", "0.448 px"]
    printed = ["succeeded; run record in runs/20270101-000000-x", "console: http://127.0.0.1:5/?token=abc", "0.449 px"]
    assert normalised(shown)[:2] == normalised(printed)[:2]
    assert normalised(shown)[2] != normalised(printed)[2]
