"""``spm run`` under hostile conditions, with real kernel-enforced failures and real signals:

- a full disk (a small tmpfs, when the tests may mount one) and a file-size limit (RLIMIT_FSIZE,
  for anyone): the arms still go through their safe stop, the process says what is missing and
  where each arm ended (measured on the backend, since the record cannot say it), exits 1; what was
  written is whole lines, and no empty or temporary summary is left;
- SIGINT and SIGTERM during the start-up imports, right after the handlers are in, mid-run and at
  random moments: exit 130, one line, no traceback (or, as the run ends, the run's own outcome);
  a burst of signals does not cut the safe stop short;
- SIGKILL at random moments: every line of ``events.jsonl`` is one whole event;
- every fault the dry run injects: every arm that can still move ends at its safe pose;
- ``--out`` onto a file, a device or a folder that cannot be created: exit 2 naming it.
"""

from __future__ import annotations

import json
import os
import random
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SETUP, TWO_ARM, run_spm, workflow

SAFE_POSITION_MM = [0, 0, -40]
"""Both arms' ``safe_pose`` in conftest's SETUP."""


def spm_command(*args) -> list[str]:
    return [sys.executable, "-m", "spm.cli.main", *map(str, args)]


def start_spm(*args, **popen) -> subprocess.Popen:
    return subprocess.Popen(spm_command(*args), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def record_lines(out: Path) -> list[dict]:
    """The events of ``out``, asserting that the file is whole lines, each one JSON event, numbered
    from 1 without a gap."""
    data = (out / "events.jsonl").read_bytes()
    assert data == b"" or data.endswith(b"\n"), f"torn last line: {data[-120:]!r}"
    events = [json.loads(line) for line in data.decode("utf-8").splitlines()]
    assert [e["seq"] for e in events] == list(range(1, len(events) + 1))
    return events


def last_positions_mm(events: list[dict]) -> dict[str, list[float]]:
    """Each arm's last measured position in the record."""
    last: dict[str, list[float]] = {}
    for e in events:
        if e["type"] == "measured" and "pose" in e:
            last[e["arm"]] = e["pose"]["position_mm"]
    return last


def assert_safe(events: list[dict], arms: set[str], safe_mm=SAFE_POSITION_MM) -> None:
    """Each of ``arms`` went through a safe stop and ended at its safe pose: its last measured
    position is there, or it never moved and its safe stop found it there (``already_safe``)."""
    positions = last_positions_mm(events)
    for arm in arms:
        stops = [e for e in events if e["type"] == "safe_stop" and e["arm"] == arm]
        assert stops, f"{arm} had no safe stop"
        if arm in positions:
            assert np.allclose(positions[arm], safe_mm, atol=0.5), (arm, positions[arm])
        else:
            assert all(e.get("already_safe") for e in stops), (arm, stops)


# ---------------------------------------------------------------- --out
@pytest.mark.parametrize(
    "target, words",
    [
        ("a_file", "exists and is not a folder"),
        ("/dev/null", "exists and is not a folder"),
        ("/proc/x", "cannot create the run record folder: No such file or directory"),
        ("a_file/run", "cannot create the run record folder: Not a directory"),
    ],
)
def test_out_that_cannot_be_a_record_folder_is_exit_2_naming_it(write, tmp_path, target, words):
    wf = write(workflow(TWO_ARM))
    (tmp_path / "a_file").write_text("keep me\n")
    out = tmp_path / target if not target.startswith("/") else Path(target)
    res = run_spm("run", wf, "--out", out)
    assert res.code == 2, res.out + res.err
    assert res.err == f"spm: error: --out {out}: {words}" + (" (a run record is a folder of files)" if "not a folder" in words else "") + "\n"
    assert (tmp_path / "a_file").read_text() == "keep me\n"


# ---------------------------------------------------------------- a full disk
@contextmanager
def full_disk(free_bytes: int):
    """A 64 KiB tmpfs with ``free_bytes`` left (the rest taken by a filler file): a disk that
    fills during the run. Needs the right to mount (root); skips otherwise."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root; test_a_file_size_limit covers this without")
    mount_point = Path(tempfile.mkdtemp(prefix="spm-full-disk-"))
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount_point)], capture_output=True, text=True)
    if mounted.returncode != 0:
        mount_point.rmdir()
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        (mount_point / "filler").write_bytes(b"\0" * (64 * 1024 - free_bytes))
        assert shutil.disk_usage(mount_point).free == free_bytes
        yield mount_point
    finally:
        subprocess.run(["umount", str(mount_point)], check=True)
        mount_point.rmdir()


INCOMPLETE = re.compile(
    r"spm: error: the run record in (?P<out>\S+) is incomplete: writing events.jsonl failed after event (?P<seq>\d+): "
    r"\[Errno (?P<errno>\d+)\] (?P<why>[^;]+); not written: (?P<lost>\d+) later events?(?P<summary> and summary.json)?\n"
)


@pytest.mark.parametrize("free_bytes", [4096, 8192])
def test_a_disk_that_fills_mid_run_still_safe_stops_every_arm(write, free_bytes):
    """4 KiB free: the disk fills while psm2 grasps and pulls the tissue; 8 KiB: while psm1 starts
    probing with psm2 holding it. Either way psm2 lets go and retreats, and both arms end at their
    safe pose, as the backend measures them and the progress lines show: nothing of it needs the disk."""
    wf = write(workflow(TWO_ARM))
    with full_disk(free_bytes) as disk:
        out = disk / "run"
        res = run_spm("run", wf, "--out", out)
        assert res.code == 1, res.out + res.err
        assert "Traceback" not in res.err and "internal error" not in res.err
        said = INCOMPLETE.search(res.err)
        assert said, res.err
        assert said["out"] == str(out) and said["errno"] == "28" and said["why"] == "No space left on device" and said["summary"]
        assert "spm: after the safe stop, as the backend measures them: psm1 at its safe pose; psm2 at its safe pose\n" in res.err
        assert f"spm: no report: `spm report {out}` builds one from what was written\n" in res.err
        # the run stopped because of its record, and psm2, which held or was grasping the tissue, went through its safe stop
        reason = "the run record could not be written (writing events.jsonl failed after event"
        assert re.search(rf"^\[ *[\d.]+ s\]   safe stop psm2: .*{re.escape(reason)}", res.out, re.M), res.out
        assert re.search(rf"^failed: (hold_tissue|probe): {re.escape(reason)} {said['seq']}: \[Errno 28\]", res.out, re.M), res.out
        # what was written is whole events up to the one named, and nothing else is on the disk
        events = record_lines(out)
        assert len(events) == int(said["seq"]) and int(said["lost"]) > 0
        assert sorted(os.listdir(out)) == ["events.jsonl"]


def test_a_disk_full_before_the_first_event_moves_nothing(write):
    wf = write(workflow(TWO_ARM))
    with full_disk(0) as disk:
        out = disk / "run"
        res = run_spm("run", wf, "--out", out)
        assert res.code == 1, res.out + res.err
        assert "Traceback" not in res.err
        assert "writing events.jsonl failed before its first event: [Errno 28] No space left on device" in res.err
        assert "as the backend measures them" not in res.err  # no arm was even enabled
        assert "safe stop" not in res.out and "(retraction on psm2)" not in res.out
        assert (out / "events.jsonl").read_bytes() == b"" and sorted(os.listdir(out)) == ["events.jsonl"]


def file_size_limit(limit_bytes: int):
    """A ``preexec_fn``: every file the process writes stops at ``limit_bytes`` (EFBIG beyond,
    SIGXFSZ ignored as a daemon would): a kernel-enforced write failure that needs no privilege."""

    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return apply


@pytest.mark.parametrize("as_json", [False, True])
def test_a_file_size_limit_mid_run_still_safe_stops_every_arm(write, tmp_path, as_json):
    """events.jsonl may not grow past 6000 bytes (it reaches ~14 kB): the run stops in
    hold_tissue; the small summary.json still fits and says the record is incomplete."""
    wf = write(workflow(TWO_ARM))
    out = tmp_path / "run"
    proc = subprocess.run(spm_command("run", wf, "--out", out, *(["--json"] if as_json else [])), cwd=ROOT, capture_output=True, text=True, timeout=120, preexec_fn=file_size_limit(6000))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    said = INCOMPLETE.search(proc.stderr)
    assert said and said["errno"] == "27" and said["why"] == "File too large" and not said["summary"], proc.stderr
    assert "psm1 at its safe pose; psm2 at its safe pose" in proc.stderr
    events = record_lines(out)
    assert len(events) == int(said["seq"]) and (out / "events.jsonl").stat().st_size <= 6000
    summary = json.loads((out / "summary.json").read_text())
    assert summary["record"] == {
        "complete": False,
        "problem": f"writing events.jsonl failed after event {said['seq']}: [Errno 27] File too large",
        "events_written": len(events),
        "events_not_written": int(said["lost"]),
    }
    status = {s["id"]: (s["status"], s["reason"]) for s in summary["subtasks"]}
    assert status["hold_tissue"][0] == "failed" and status["hold_tissue"][1].startswith("the run record could not be written")
    assert status["probe"][0] == "skipped"
    assert sorted(os.listdir(out)) == ["events.jsonl", "summary.json"]
    if as_json:
        assert json.loads(proc.stdout) == summary


# ---------------------------------------------------------------- signals
def catches_sigterm(pid: int) -> bool:
    """Whether process ``pid`` has a handler for SIGTERM (``SigCgt`` in /proc): spm's are in."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    mask = next(line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:"))
    return bool(int(mask, 16) & (1 << (signal.SIGTERM - 1)))


def wait_until(condition, proc: subprocess.Popen, what: str, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert proc.poll() is None, f"spm ended ({proc.returncode}) before {what}: {proc.communicate()}"
        assert time.monotonic() < deadline, f"no {what} within {timeout_s} s"
        time.sleep(0.002)


def recorded(out: Path, predicate) -> bool:
    try:
        lines = (out / "events.jsonl").read_text().splitlines()
    except FileNotFoundError:
        return False
    return any(predicate(json.loads(line)) for line in lines if line.endswith("}"))


def assert_interrupted(proc: subprocess.Popen, signame: str) -> str:
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    assert f"spm: interrupted ({signame})" in err.splitlines()[-1], err
    return err


IMPORT_DRIVER = """
import importlib.abc, os, signal, sys
SIG, WHERE = getattr(signal, sys.argv[1]), sys.argv[2]
MODULE = WHERE.removeprefix("exec in ")

class SignalOnImport(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == MODULE:
            sys.meta_path.remove(self)
            if WHERE.startswith("exec in "):  # as while a dataclass's methods are exec'd from a string
                exec("os.kill(os.getpid(), SIG)", {"os": os, "SIG": SIG})
            else:
                os.kill(os.getpid(), SIG)
        return None

from spm.cli.main import main
if MODULE in sys.modules:
    sys.exit(99)  # imported before main(): this would not test the start-up
sys.meta_path.insert(0, SignalOnImport())
sys.argv = ["spm", *sys.argv[3:]]
sys.exit(main())
"""


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("module", ["pluggy", "pydantic", "spm.plan.validate", "numpy", "exec in pluggy"])
def test_a_signal_during_the_start_up_imports_is_exit_130_without_traceback(write, tmp_path, signame, module):
    """The signal arrives while ``module`` is being imported by ``spm run`` (the process sends it
    to itself from an import hook, so that it lands there every time); "exec in": inside an exec()
    of a string during that import, after which CPython remembers the KeyboardInterrupt, handled or
    not, and (under ``python -m``) ends the process by SIGINT instead of exit 130."""
    (tmp_path / "signal_driver.py").write_text(IMPORT_DRIVER)
    out = tmp_path / "run"
    # run with -m, as the tests run spm: CPython then checks, after SystemExit, whether a
    # KeyboardInterrupt went through an exec() of a string (a script exits before that check)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")]))}
    command = [sys.executable, "-m", "signal_driver", signame, module, "run", str(write(workflow(TWO_ARM))), "--out", str(out)]
    proc = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err = assert_interrupted(proc, signame)
    assert err == f"spm: interrupted ({signame})\n"
    assert not out.exists()


@pytest.mark.parametrize("signame, delay_s", [("SIGINT", 0.0), ("SIGTERM", 0.0), ("SIGINT", 0.05), ("SIGTERM", 0.2)])
def test_a_signal_right_after_start_up_is_exit_130_without_traceback(write, tmp_path, signame, delay_s):
    """``delay_s`` after spm's handlers are in (seen in /proc): still importing, or already running."""
    proc = start_spm("run", write(workflow(TWO_ARM)), "--out", tmp_path / "run", "-q")
    wait_until(lambda: catches_sigterm(proc.pid), proc, "spm's signal handlers")
    time.sleep(delay_s)
    proc.send_signal(getattr(signal, signame))
    assert_interrupted(proc, signame)


MID_RUN = {
    "homing": lambda e: e["type"] == "backend",
    "retraction": lambda e: e["type"] == "subtask_start" and e["subtask"] == "hold_tissue",
    "probing": lambda e: e["type"] == "subtask_start" and e["subtask"] == "probe",
}


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM", "SIGHUP"])  # SIGHUP: the terminal was closed
@pytest.mark.parametrize("moment", list(MID_RUN))
def test_a_signal_mid_run_safe_stops_and_exits_130(write, tmp_path, signame, moment):
    """At 20x real time the run lasts seconds (as fast as possible it ends 15 ms after the retraction
    starts, and a CI run's signal came after run_end), so the signal lands mid-run."""
    out = tmp_path / "run"
    setup = SETUP + "  backends:\n    dry-run:\n      real_time_factor: 20\n"
    proc = start_spm("run", write(workflow(TWO_ARM, setup)), "--out", out, "-q")
    wait_until(lambda: recorded(out, MID_RUN[moment]), proc, f"the {moment}")
    proc.send_signal(getattr(signal, signame))
    assert_interrupted(proc, signame)
    events = record_lines(out)
    assert events[-1]["type"] == "run_end" and events[-1]["status"] == "aborted"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "aborted" and summary["reason"] == "interrupted by the operator"
    assert_safe(events, {"psm1", "psm2"} if moment != "homing" else set(last_positions_mm(events)))


def test_a_burst_of_signals_does_not_cut_the_safe_stop_short(write, tmp_path):
    """SIGINT, then SIGTERM and SIGINT again at once, while psm1 probes and psm2 holds the tissue:
    the first stops the run; the others are counted, and neither psm2's release nor the retreats
    are cut short."""
    out = tmp_path / "run"
    proc = start_spm("run", write(workflow(TWO_ARM)), "--out", out, "-q")
    wait_until(lambda: recorded(out, MID_RUN["probing"]), proc, "the probing")
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
        proc.send_signal(sig)
    err = assert_interrupted(proc, "SIGINT")
    assert re.search(r"; \d+ later signals? ignored while stopping$", err.splitlines()[-1]), err
    events = record_lines(out)
    assert not [e for e in events if e["type"] == "fault" and "safe stop incomplete" in e["reason"]]
    assert_safe(events, {"psm1", "psm2"})
    assert [e["subtask"] for e in events if e["type"] == "safe_stop" and e["arm"] == "psm2" and not e.get("already_safe")] == ["hold_tissue"]
    assert json.loads((out / "summary.json").read_text())["status"] == "aborted"


def test_signals_at_random_moments_end_safe_and_consistent(write, tmp_path):
    """SIGINT or SIGTERM at random moments of a run: 130 with the run aborted and both arms at their
    safe pose, or, when it lands as the run ends, the run's own exit code with the summary agreeing.
    Never a traceback, always a whole record."""
    wf = write(workflow(TWO_ARM))
    rng = random.Random(130)
    for i in range(6):
        signame, delay_s = rng.choice(["SIGINT", "SIGTERM"]), rng.uniform(0.0, 0.8)
        out = tmp_path / f"run{i}"
        proc = start_spm("run", wf, "--out", out, "-q")
        wait_until(lambda out=out: (out / "events.jsonl").is_file(), proc, "the record")
        time.sleep(delay_s)
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=120)
        assert "Traceback" not in err, (signame, delay_s, err)
        events = record_lines(out)
        summary = json.loads((out / "summary.json").read_text())
        assert events[-1]["type"] == "run_end" and events[-1]["status"] == summary["status"], (signame, delay_s)
        if proc.returncode == 130:
            assert summary["status"] == "aborted" and err.splitlines()[-1] == f"spm: interrupted ({signame})", (signame, delay_s, err)
            assert_safe(events, {e["arm"] for e in events if e["type"] == "state" and e.get("state") == "ENABLED" and "subtask" not in e})  # every arm enabled and homed
        else:
            assert (proc.returncode, summary["status"]) == (0, "succeeded"), (signame, delay_s, proc.returncode, err)


def test_sigkill_at_random_moments_leaves_only_whole_events(write, tmp_path):
    """SIGKILL cannot be handled: what it leaves must still be whole events, and a summary is
    whole or absent (never a summary.json.tmp)."""
    wf = write(workflow(TWO_ARM))
    moments = random.Random(15).sample([i / 100 for i in range(0, 80)], 4)
    for i, delay_s in enumerate(moments):
        out = tmp_path / f"run{i}"
        proc = start_spm("run", wf, "--out", out, "-q")
        wait_until(lambda out=out: (out / "events.jsonl").is_file(), proc, "the record")
        time.sleep(delay_s)
        proc.kill()
        proc.communicate(timeout=60)
        events = record_lines(out)  # whole lines, numbered without a gap
        assert events and events[0]["type"] == "run_start", delay_s
        left = set(os.listdir(out)) - {"events.jsonl", "report.html"}
        assert left <= {"summary.json"}, (delay_s, left)
        if left:
            assert json.loads((out / "summary.json").read_text())["procedure"] == "proc"


# ---------------------------------------------------------------- every fault the dry run injects
@pytest.mark.parametrize(
    "fault, moving",
    [
        ("{kind: move_timeout, arm: psm1, at_command: 2}", {"psm1", "psm2"}),
        ("{kind: goal_refused, arm: psm1, at_command: 1}", {"psm1", "psm2"}),
        ("{kind: arm_fault, arm: psm2, at_command: 3}", {"psm1"}),  # psm2 is in FAULT: it refuses every command
    ],
)
def test_every_injected_arm_fault_ends_with_every_movable_arm_safe(write, tmp_path, fault, moving):
    out = tmp_path / "run"
    res = run_spm("run", write(workflow(TWO_ARM, SETUP + f"  backends:\n    dry-run:\n      faults: [{fault}]\n")), "--out", out, "-q")
    assert res.code == 1, res.out + res.err
    events = record_lines(out)
    assert events[-1]["type"] == "run_end" and (out / "summary.json").is_file()
    assert_safe(events, moving)
    for arm in {"psm1", "psm2"} - moving:
        assert any(e["type"] == "fault" and e.get("arm") == arm and "safe stop incomplete" in e["reason"] for e in events), arm


def test_a_camera_without_frames_ends_with_both_arms_safe(tmp_path):
    """The shipped cholecystectomy: psm2 retracts and holds the gallbladder, psm1's blunt
    dissection gets no frame: psm2 lets go, both arms retreat to their safe pose."""
    shutil.copytree(ROOT / "workflows", tmp_path / "workflows")
    path = tmp_path / "workflows" / "cholecystectomy.yaml"
    text = path.read_text()
    assert "      tracking_noise_mm: 0.05\n" in text
    path.write_text(text.replace("      tracking_noise_mm: 0.05\n", "      tracking_noise_mm: 0.05\n      faults: [{kind: camera_no_frame, camera: stereo, at_command: 1}]\n"))
    out = tmp_path / "run"
    res = run_spm("run", path, "--out", out, "-q", "--seed", "1")
    assert res.code == 1, res.out + res.err
    assert "camera" in res.err
    events = record_lines(out)
    assert_safe(events, {"psm1", "psm2"})
    assert [e["subtask"] for e in events if e["type"] == "safe_stop" and e["arm"] == "psm2" and not e.get("already_safe")] == ["retract_gallbladder"]
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"


def test_an_image_the_disk_cannot_take_stops_the_run_safely_and_the_events_go_on(tmp_path):
    """No file may grow past 300 kB: the first stereo pair (a PNG of about 450 kB) cannot be
    written. Before the fix ``cv2.imwrite`` returned False unread and the run went on without it.
    Now the record names the image, the dissection ends through its safe stop, the events of the
    safe stop are still written (events.jsonl is far from the limit), and no torn PNG is left."""
    out = tmp_path / "run"
    wf = ROOT / "workflows" / "cholecystectomy.yaml"
    proc = subprocess.run(spm_command("run", wf, "--out", out, "--seed", "1"), cwd=ROOT, capture_output=True, text=True, timeout=120, preexec_fn=file_size_limit(300_000))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
    problem = re.search(r"is incomplete: writing (images/\S+_(?:left|right)\.png) failed after event (\d+): \[Errno 27\] File too large", proc.stderr)
    assert problem, proc.stderr
    assert "psm1 at its safe pose; psm2 at its safe pose" in proc.stderr
    events = record_lines(out)
    after = [e for e in events if e["seq"] > int(problem[2])]
    assert {e["arm"] for e in after if e["type"] == "safe_stop"} == {"psm1", "psm2"}, "the safe stop is recorded"
    assert not (out / problem[1]).exists() and all(p.stat().st_size < 300_000 for p in (out / "images").iterdir())
    pair = problem[1].rsplit("_", 1)[0]
    assert not list((out / "images").glob(".*.partial")) and not list(out.glob(f"{pair}_*.png")), "no partial file, no half pair"
    summary = json.loads((out / "summary.json").read_text())
    status = {s["id"]: (s["status"], s["reason"]) for s in summary["subtasks"]}
    assert status["dissect_calot_triangle"][0] == "failed" and "the run record could not be written" in status["dissect_calot_triangle"][1]
    assert summary["record"]["complete"] is False and summary["record"]["events_not_written"] == 0
