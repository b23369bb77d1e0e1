"""docs/plugins.md, executed: every code block of the tutorial, in order.

- a block with ``file=PATH`` in its info string is appended to ``PATH`` (in a fresh folder);
- a ``console`` block runs each ``$ command`` line; the lines under it are the output it must
  show, in order (``...`` alone skips any lines, ``...`` inside a line matches anything); every
  command must exit 0, or the block's ``exit=N``;
- a ``python`` block without ``file=`` runs as a script and must exit 0.

``pip install -e ./spm-tap`` is run as a real install of the tutorial's distribution into a folder
of its own (``pip install --target``), which the ``spm`` commands then see on ``PYTHONPATH`` and
discover through the ``spm`` entry point, as a user's environment would.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import run_spm

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "plugins.md"
FENCE = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```$", re.S | re.M)


@dataclass
class Block:
    lang: str
    attrs: dict[str, str]
    text: str
    line: int


def blocks(text: str) -> list[Block]:
    out = []
    for m in FENCE.finditer(text):
        attrs = dict(a.split("=", 1) for a in m.group(2).split() if "=" in a)
        out.append(Block(m.group(1), attrs, m.group(3), text.count("\n", 0, m.start()) + 1))
    return out


def console_steps(text: str) -> list[tuple[str, list[str]]]:
    """``[(command, expected output lines)]`` of a console block."""
    steps: list[tuple[str, list[str]]] = []
    for line in text.splitlines():
        if line.startswith("$ "):
            steps.append((line[2:], []))
        elif steps:
            steps[-1][1].append(line)
    return steps


def matches_in_order(expected: list[str], actual: list[str]) -> str | None:
    """None if every expected line matches an actual line, in order; else the first that does not."""
    i = 0
    for want in expected:
        if want.strip() == "...":
            continue
        pattern = re.compile(".*".join(re.escape(part) for part in want.split("...")) + r"\Z")
        while i < len(actual) and not pattern.fullmatch(actual[i].rstrip()):
            i += 1
        if i == len(actual):
            return want
        i += 1
    return None


def pip_install(src: Path, site: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "--disable-pip-version-check", "--no-input"]
    cmd += ["--no-build-isolation", "--target", str(site), str(src)]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PIP_REQUIRE_VIRTUALENV")}
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=src.parent, timeout=300)


def test_the_doc_has_the_blocks_the_tutorial_needs():
    kinds = [(b.lang, "file" in b.attrs) for b in blocks(DOC.read_text())]
    assert ("python", True) in kinds and ("console", False) in kinds and ("yaml", True) in kinds


def test_every_block_of_the_plugin_tutorial_runs(tmp_path):
    site = tmp_path / "site"
    env = {"PYTHONPATH": str(site)}
    for block in blocks(DOC.read_text()):
        where = f"docs/plugins.md:{block.line}"
        if "file" in block.attrs:
            path = tmp_path / block.attrs["file"]
            path.parent.mkdir(parents=True, exist_ok=True)
            with path.open("a") as f:
                f.write(block.text + "\n")
        elif block.lang == "console":
            want_code = int(block.attrs.get("exit", "0"))
            for command, expected in console_steps(block.text):
                argv = shlex.split(command)
                if argv[:3] == ["pip", "install", "-e"]:
                    proc = pip_install(tmp_path / argv[3], site)
                    assert proc.returncode == 0, f"{where}: {command}\n{proc.stdout}\n{proc.stderr}"
                    continue
                assert argv[0] == "spm", f"{where}: the harness runs pip and spm only, not {argv[0]!r}"
                result = run_spm(*argv[1:], cwd=tmp_path, env=env)
                output = (result.out + result.err).splitlines()
                assert result.code == want_code, f"{where}: {command} exited {result.code}\n{result.out}\n{result.err}"
                missing = matches_in_order(expected, output)
                assert missing is None, f"{where}: {command}: no output line matches {missing!r}:\n" + "\n".join(output)
        elif block.lang == "python":
            proc = subprocess.run([sys.executable, "-c", block.text], cwd=tmp_path, capture_output=True, text=True, timeout=120, env={**os.environ, **env})
            assert proc.returncode == 0, f"{where}: the block failed:\n{proc.stdout}\n{proc.stderr}"
        else:
            pytest.fail(f"{where}: a {block.lang} block without file= is not executed: give it one, or make it console/python")
