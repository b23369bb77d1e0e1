"""Shared helpers: run the real ``spm`` CLI in a subprocess; write workflows with a line marker."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARK = "#!"
"""Put ``#!`` at the end of the YAML line an error must point at."""


@dataclass
class Result:
    code: int
    out: str
    err: str

    def json(self):
        return json.loads(self.out)


def run_spm(*args: str, cwd: Path | None = None, env: dict | None = None, unset: tuple[str, ...] = (), timeout: float = 120) -> Result:
    """Run ``python -m spm.cli.main ARGS`` with ``env`` added to (and ``unset`` removed from) ours."""
    full_env = {k: v for k, v in os.environ.items() if k not in unset}
    full_env.update(env or {})
    proc = subprocess.run(
        [sys.executable, "-m", "spm.cli.main", *map(str, args)],
        cwd=cwd or ROOT,
        env=full_env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return Result(proc.returncode, proc.stdout, proc.stderr)


def events(out: Path) -> list[dict]:
    """The events of a run record folder."""
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def marked_line(text: str) -> int:
    """1-based line of the ``#!`` marker in ``text``."""
    for i, line in enumerate(text.splitlines(), start=1):
        if line.rstrip().endswith(MARK):
            return i
    raise AssertionError("no #! marker in the YAML")


SETUP = """
setup:
  backend: dry-run
  arms:
    psm1:
      workspace: {yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [25, 200]}
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40]}
    psm2:
      workspace: {yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [25, 200]}
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40]}
  cameras:
    stereo: {image_size_px: [320, 240], focal_px: 400, baseline_mm: 5}
"""


TWO_ARM = """
id: proc
phases:
  - id: p
    subtasks:
      - id: hold_tissue
        type: retraction
        arm: psm2
        params: {grasp_point_mm: [10, -5, -120], pull_mm: [0, 12, 8]}
      - id: probe
        type: sequence
        arm: psm1
        after: [hold_tissue]
        primitives:
          - move_to: {position_mm: [0, 0, -110], speed_mm_s: 10}
          - penetrate: {depth_mm: 3, speed_mm_s: 2}
          - retreat: {speed_mm_s: 20}
"""
"""A procedure body: psm2 retracts and holds, then psm1 probes and penetrates (for ``workflow``)."""


SEQUENCE = """
id: proc
phases:
  - id: p
    subtasks:
      - id: probe
        type: sequence
        arm: psm1
        primitives:
{primitives}
"""
"""A procedure body: one psm1 ``sequence`` subtask ``probe``; ``{primitives}`` its primitives, each
line indented by 10 spaces (``          - move_to: {...}``), for ``workflow``."""


def confirmed_on_the_console(operator):
    """Hand-overs that ``operator`` (a :class:`spm.console.operator.Operator`) confirms at once, as
    a page would."""
    from spm.run.handover import HandOvers

    real_ask = operator.ask_hand_over

    def ask(subtask: str, name: str) -> None:
        real_ask(subtask, name)
        operator.command("confirm_hand_over", "page-test", subtask=subtask)

    operator.ask_hand_over = ask
    return HandOvers(True, "the test's operator confirms each hand-over")


def workflow(body: str, setup: str = SETUP) -> str:
    """``spm: 1`` + a procedure body (indented under ``procedure:``) + the standard two-arm setup."""
    return "spm: 1\nprocedure:\n" + textwrap.indent(textwrap.dedent(body).strip("\n"), "  ") + "\n" + setup.lstrip("\n")


@pytest.fixture
def write(tmp_path):
    def _write(text: str, name: str = "workflow.yaml") -> Path:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return path

    return _write
