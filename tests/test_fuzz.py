"""The bounded fuzz suite (issue 15): Hypothesis drives hostile workflows, command lines and run
records through the real ``spm`` command, in-process; any finding of :func:`spm.testing.fuzz.judge`
fails the test with the case that produced it (Hypothesis shrinks it first). ``make fuzz`` runs the
same generators for much longer (``bench/fuzz.py``).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spm.testing import fuzz

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = (ROOT / "workflows" / "cholecystectomy.yaml").read_text()
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True, database=None)


@pytest.fixture(scope="module")
def scratch():
    folder = Path(tempfile.mkdtemp(prefix="spm-fuzz-"))
    shutil.copytree(ROOT / "workflows" / "lib", folder / "lib")  # the shipped workflow's use: lines resolve
    fuzz.warm_up()
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def _assert_no_findings(outcome: fuzz.Outcome, case: str) -> None:
    assert not outcome.findings, f"{outcome.findings}\n--- case ---\n{case[:3000]}\n--- output ---\n{outcome.out[-2000:]}"


@FAST
@given(text=fuzz.mutated(SHIPPED))
def test_mutated_shipped_workflow_validates_or_is_refused_at_a_real_line(scratch, text):
    _assert_no_findings(fuzz.validate_text(text, scratch), text)


@settings(FAST, max_examples=80)
@given(text=fuzz.random_documents())
def test_random_documents_are_refused_cleanly(scratch, text):
    _assert_no_findings(fuzz.validate_text(text, scratch), text)


@settings(FAST, max_examples=12)
@given(text=fuzz.mutated(fuzz.SMALL_RUN))
def test_a_mutated_workflow_that_validates_also_runs(scratch, text):
    _assert_no_findings(fuzz.run_if_valid(text, scratch), text)


@pytest.fixture(scope="module")
def files(scratch):
    return fuzz.hostile_files(scratch / "files")


COMMANDS = ("validate", "describe", "disparity", "locate", "calibrate", "report", "replay", "plugins")


@settings(FAST, max_examples=80)
@given(data=st.data())
def test_hostile_command_lines_are_usage_errors_not_crashes(files, data):
    argv = data.draw(fuzz.command_lines(COMMANDS, files))
    code, out, seconds = fuzz.run_cli(argv)
    assert not fuzz.judge(code, out, seconds), f"spm {' '.join(argv)}\n{out[-2000:]}"


@pytest.fixture(scope="module")
def record(scratch):
    path = scratch / "small.yaml"
    path.write_text(fuzz.SMALL_RUN)
    out = scratch / "record"
    code, text, _ = fuzz.run_cli(["run", str(path), "--out", str(out), "-q", "--seed", "1"])
    assert code == 0, text
    return out


@settings(FAST, max_examples=30)
@given(data=st.data())
def test_mutated_run_records_give_a_report_or_a_clear_error(record, data):
    events = (record / "events.jsonl").read_text()
    mutated = data.draw(fuzz.mutated_records(events))
    folder = Path(tempfile.mkdtemp(dir=record.parent))
    (folder / "events.jsonl").write_text(mutated)
    shutil.copy(record / "summary.json", folder / "summary.json")
    code, out, seconds = fuzz.run_cli(["report", str(folder)])
    assert not fuzz.judge(code, out, seconds), f"{out[-2000:]}\n--- events ---\n{mutated[:3000]}"
    shutil.rmtree(folder, ignore_errors=True)
