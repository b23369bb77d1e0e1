"""The engine on the dry-run backend: the run record, hand-overs, injected faults, safe state."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ROOT, SETUP, events, run_spm, workflow

from spm.plan.validate import validate_file
from spm.run.engine import Engine

TWO_ARM = """
id: proc
phases:
  - id: p
    subtasks:
      - id: look
        performed_by: surgeon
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
          - open_jaw: {angle_deg: 45}
          - pull_out: {distance_mm: 6, speed_mm_s: 5}
          - close_jaw: {}
          - retreat: {speed_mm_s: 20}
      - id: check
        performed_by: surgeon
  - id: q
    subtasks:
      - id: later
        performed_by: surgeon
"""


def with_faults(faults: str) -> str:
    return workflow(TWO_ARM, SETUP + f"  backends:\n    dry-run:\n      faults: {faults}\n")


def test_run_writes_a_complete_record(write, tmp_path):
    out = tmp_path / "run"
    res = run_spm("run", write(workflow(TWO_ARM)), "--out", out, "--seed", "4")
    assert res.code == 0, res.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "succeeded"
    assert summary["procedure"] == "proc" and summary["backend"] == "dry-run"
    assert [s["id"] for s in summary["subtasks"]] == ["look", "hold_tissue", "probe", "check", "later"]
    for s in summary["subtasks"]:
        assert set(s) == {"id", "type", "status", "reason", "iterations", "duration_s"}
        assert s["status"] == "succeeded"
    ev = events(out)
    assert [e["seq"] for e in ev] == list(range(1, len(ev) + 1))
    assert all("t_sim_s" in e and "t_wall_s" in e for e in ev)
    kinds = {e["type"] for e in ev}
    assert {"run_start", "state", "command", "measured", "hand_over", "subtask_end", "release", "run_end"} <= kinds
    commands = [e for e in ev if e["type"] == "command" and e["subtask"] == "probe"]
    assert any(c["command"] == "move_cp" and c["target"]["position_mm"] == [0.0, 0.0, -110.0] for c in commands)
    # the retraction held the tissue through the phase and released it at its end
    release = next(e for e in ev if e["type"] == "release")
    probe_end = next(e for e in ev if e["type"] == "subtask_end" and e["subtask"] == "probe")
    assert release["seq"] > probe_end["seq"] and release["subtask"] == "hold_tissue"


def test_simulated_time_runs_faster_than_real_time(tmp_path):
    wf = validate_file(ROOT / "workflows" / "cholecystectomy.yaml")
    result = Engine(wf, tmp_path / "run", seed=1).run()
    assert result.exit_code == 0
    ev = events(tmp_path / "run")
    # the dry run never waits in real time: its clock runs ahead of the wall's (how far ahead is a
    # speed figure, for bench/, not a unit test: 8x under a load of 10 on 2 cores, 10x+ idle)
    assert ev[-1]["t_sim_s"] > 2 * ev[-1]["t_wall_s"]


def test_move_timeout_aborts_with_arms_safe_and_record_complete(write, tmp_path):
    out = tmp_path / "run"
    res = run_spm("run", write(with_faults("[{kind: move_timeout, arm: psm1, at_command: 2}]")), "--out", out)
    assert res.code == 1, res.out + res.err
    summary = json.loads((out / "summary.json").read_text())
    status = {s["id"]: s for s in summary["subtasks"]}
    assert summary["status"] == "aborted"
    assert status["probe"]["status"] == "aborted" and "timeout" in status["probe"]["reason"]
    assert status["hold_tissue"]["status"] == "succeeded"
    assert status["check"]["status"] == "skipped" and status["later"]["status"] == "skipped"
    ev = events(out)
    assert ev[-1]["type"] == "run_end" and ev[-1]["status"] == "aborted"
    states = [e["state"] for e in ev if e["type"] == "state" and e.get("subtask") == "probe"]
    assert states[-2:] == ["safe_stop", "aborted"]
    # both arms end at their safe pose: the last measured pose of each arm
    for arm in ("psm1", "psm2"):
        last = [e for e in ev if e["type"] == "measured" and e["arm"] == arm and "pose" in e][-1]
        assert np.allclose(last["pose"]["position_mm"], [0, 0, -40], atol=0.5), (arm, last)
    # the retractor let go of the tissue (jaw opened) before retreating
    psm2_stop = [e for e in ev if e["type"] == "command" and e["arm"] == "psm2" and e["primitive"] == "safe_stop"]
    assert [c["command"] for c in psm2_stop] == ["jaw.move_jp", "move_cp"]


@pytest.mark.parametrize(
    "fault, status, words",
    [
        ("[{kind: arm_fault, arm: psm2, at_command: 3}]", "failed", "FAULT"),
        ("[{kind: goal_refused, arm: psm1, at_command: 1}]", "failed", "refused the goal"),
    ],
)
def test_arm_faults_fail_the_subtask_and_stop_the_run(write, tmp_path, fault, status, words):
    out = tmp_path / "run"
    res = run_spm("run", write(with_faults(fault)), "--out", out, "-q")
    assert res.code == 1
    summary = json.loads((out / "summary.json").read_text())
    bad = [s for s in summary["subtasks"] if s["status"] not in ("succeeded", "skipped")]
    assert len(bad) == 1 and bad[0]["status"] == status and words in bad[0]["reason"]
    assert summary["subtasks"][-1]["status"] == "skipped"


def test_camera_without_frame_is_a_fault(tmp_path):
    from spm.backend import NoFrame
    from spm.run.execution import RunContext  # noqa: F401 - the API a perception subtask uses

    text = workflow(TWO_ARM, SETUP + "  backends:\n    dry-run:\n      faults: [{kind: camera_no_frame, camera: stereo, at_command: 1}]\n")
    path = tmp_path / "w.yaml"
    path.write_text(text)
    wf = validate_file(path)
    from spm_builtins.backends.dryrun.plugin import DryRun

    backend = DryRun().create(wf.setup, wf.backend_options, 0, None)
    with pytest.raises(NoFrame):
        backend.cameras["stereo"].get_stereo(0.5)
    assert backend.clock.now() == pytest.approx(0.5)
    frame = backend.cameras["stereo"].get_stereo(0.5)
    assert frame.left.shape == (240, 320, 3) and frame.stamp_s > 0.5


def test_dry_run_camera_renders_the_disparity_it_claims(tmp_path):
    import cv2

    path = tmp_path / "w.yaml"
    path.write_text(workflow(TWO_ARM))
    wf = validate_file(path)
    from spm_builtins.backends.dryrun.plugin import DryRun

    frame = DryRun().create(wf.setup, wf.backend_options, 0, None).cameras["stereo"].get_stereo(1.0)
    expected = 400 * 5 / 350.0  # f * B / Z
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=16, blockSize=5)
    disp = sgbm.compute(cv2.cvtColor(frame.left, cv2.COLOR_BGR2GRAY), cv2.cvtColor(frame.right, cv2.COLOR_BGR2GRAY)) / 16.0
    valid = disp[:, 32:-32][disp[:, 32:-32] > 0]
    assert np.median(valid) == pytest.approx(expected, abs=0.25)


def test_time_limit_and_plugin_bug_go_through_safe_stop(tmp_path):
    """A plugin whose handler raises a bug is failed via safe_stop, never left mid-motion."""
    from spm.plugins import get_registry
    from spm.subtask import SubtaskRun

    path = tmp_path / "w.yaml"
    path.write_text(workflow(TWO_ARM))
    wf = validate_file(path, registry=get_registry())
    probe = next(s for s in wf.subtasks() if s.id == "probe")

    class Buggy(SubtaskRun):
        def do_check(self):
            self.ctx.execute(self.ctx.plan[0])
            raise ZeroDivisionError("bug")

    class BuggyPlugin(type(probe.plugin)):
        run_class = Buggy

    probe.plugin = BuggyPlugin()
    result = Engine(wf, tmp_path / "run").run()
    assert result.exit_code == 1
    probe_result = next(r for r in result.results if r.id == "probe")
    assert probe_result.status == "failed" and "ZeroDivisionError" in probe_result.reason
    ev = events(tmp_path / "run")
    assert any(e["type"] == "fault" and "traceback" in e for e in ev)
    states = [e["state"] for e in ev if e["type"] == "state" and e.get("subtask") == "probe"]
    assert states[-2:] == ["safe_stop", "fault"]


def test_invalid_workflow_runs_nothing(write, tmp_path):
    text = workflow(TWO_ARM).replace("speed_mm_s: 20}", "speed_mm_s: 200}")
    out = tmp_path / "run"
    res = run_spm("run", write(text), "--out", out)
    assert res.code == 2
    assert "exceeds the limit" in res.err
    assert not out.exists()


def test_interrupt_stops_safely_and_exits_130(write, tmp_path):
    """SIGINT while a hand-over waits for the operator: safe stop, summary written, exit 130."""
    import signal
    import subprocess
    import sys

    text = workflow(TWO_ARM)
    path = write(text)
    out = tmp_path / "run"
    # a simulator's hand-overs are confirmed only when the run says so (spm run --ask): confirm
    # slowly, so that the run is waiting for the operator when SIGINT arrives
    driver = tmp_path / "driver.py"
    driver.write_text(
        "import signal, sys, time\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)  # as spm run does\n"
        "from pathlib import Path\n"
        "from spm.plan.validate import validate_file\n"
        "from spm.run.engine import Engine\n"
        "wf = validate_file(sys.argv[1])\n"
        "def slow(sub):\n"
        "    print('waiting', flush=True)\n"
        "    time.sleep(30)\n"
        "    return True\n"
        "from spm.run.handover import HandOvers\n"
        "r = Engine(wf, Path(sys.argv[2]), hand_overs=HandOvers(True, 'asked by the test'), confirm=slow).run()\n"
        "sys.exit(r.exit_code)\n"
    )
    proc = subprocess.Popen([sys.executable, str(driver), str(path), str(out)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "waiting"
    proc.send_signal(signal.SIGINT)
    code = proc.wait(timeout=30)
    assert code == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "aborted" and "interrupted" in summary["reason"]
    statuses = {s["id"]: s["status"] for s in summary["subtasks"]}
    assert statuses == {"look": "aborted", "hold_tissue": "skipped", "probe": "skipped", "check": "skipped", "later": "skipped"}
    assert events(out)[-1]["type"] == "run_end"


RECORD_LIMIT_DRIVER = """
import json, resource, signal, sys
from pathlib import Path
from spm.run.engine import Engine
from spm.plan.validate import validate_file

wf = validate_file(sys.argv[1])
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[3]), int(sys.argv[3])))  # files only: stdout is a pipe
seen = lambda event: print(json.dumps(event, default=str), flush=True)
result = Engine(wf, Path(sys.argv[2]), listeners=[seen]).run()
print(json.dumps({"exit_code": result.exit_code, "record_problem": result.record_problem, "arms": result.arms}))
"""


def test_once_the_record_cannot_be_written_only_safe_stops_move(write, tmp_path):
    """events.jsonl may not grow past 6000 bytes (RLIMIT_FSIZE, a real EFBIG from the kernel). The
    engine's listeners still see every event, on a pipe: after the last event written, the only
    commands sent are those of the safe stops, and psm1's probe never commands anything."""
    import subprocess
    import sys

    driver = tmp_path / "driver.py"
    driver.write_text(RECORD_LIMIT_DRIVER)
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, str(driver), str(write(workflow(TWO_ARM))), str(out), "6000"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    *seen, result = [json.loads(line) for line in proc.stdout.splitlines()]
    written = events(out)
    assert (out / "events.jsonl").read_bytes().endswith(b"\n") and (out / "events.jsonl").stat().st_size <= 6000
    assert written == [json.loads(json.dumps(e, default=str)) for e in seen[: len(written)]]  # what was written is what happened
    assert result["exit_code"] == 1
    assert result["record_problem"] == f"the run record could not be written (writing events.jsonl failed after event {len(written)}: [Errno 27] File too large)"
    assert result["arms"] == {"psm1": "at its safe pose", "psm2": "at its safe pose"}
    unwritten = seen[len(written):]
    commands = [e for e in unwritten if e["type"] == "command"]
    assert commands and all(c["primitive"] == "safe_stop" for c in commands), commands
    assert not [e for e in seen if e["type"] == "command" and e["subtask"] == "probe"]
    ends = {e["subtask"]: e["status"] for e in unwritten if e["type"] == "subtask_end"}
    assert ends["hold_tissue"] == "failed" and ends["probe"] == "skipped" and ends["later"] == "skipped"
    assert json.loads((out / "summary.json").read_text())["record"]["events_written"] == len(written)


@pytest.mark.parametrize("images", ["none", "all"])  # decisions, the default, runs in every other test
def test_setup_record_images_decides_which_stereo_pairs_are_kept(tmp_path, images):
    """``setup.record.images`` reaches the running subtasks: ``none`` keeps no stereo pair (the
    report's illustrations stay), ``decisions`` the pairs perception decided on, ``all`` every
    capture's pair as well."""
    import shutil

    shutil.copytree(ROOT / "workflows" / "lib", tmp_path / "lib")
    text = (ROOT / "workflows" / "cholecystectomy.yaml").read_text().replace("\nsetup:\n", f"\nsetup:\n  record: {{images: {images}}}\n", 1)
    path = tmp_path / "w.yaml"
    path.write_text(text)
    out = tmp_path / "run"
    res = run_spm("run", path, "--out", out, "--seed", "1")
    assert res.code == 0, res.err
    pairs = sorted(p.name for p in (out / "images").glob("*_left.png"))
    decided = [e.get("stereo_pair") for e in events(out) if e["type"] == "perception"]
    assert decided, "the dissection decided on frames"
    if images == "none":
        assert pairs == [] and decided == [None] * len(decided)
    else:  # every decision's pair is kept (under the capture's name when all are kept)
        assert all(pair and (out / pair["left"]).exists() and (out / pair["right"]).exists() for pair in decided)
    captures = [e for e in events(out) if e["type"] == "capture"]
    assert all(("stereo_pair" in e) == (images == "all") for e in captures)
    assert len(pairs) == (len(captures) if images == "all" else len(decided) if images == "decisions" else 0)
