"""Whole workflows over ROS: ``spm run --backend dvrk`` against ``spm dvrk-sim`` on a real master.

The Calot-triangle scenario (shortened: a shallower exposure target, a few iterations) runs its
retraction on psm2 and its blunt dissection on psm1, the images coming from the dry-run phantom
rendered by the simulator on image topics, the dissection made by the simulated jaws. Also: a
FAULT in the middle of the scenario, dVRK 2.1's TransformStamped, and no master."""

from __future__ import annotations

import json
import re

import pytest
from conftest import ROOT, SETUP, events, workflow
from dvrk_support import Listener, Master, Sim, free_port, require_ros, run_spm

RATE = "5"
"""Simulated seconds per wall second. The guarded arm's move timeout leaves 1 s of slack (backend
time) for the command round trips: at 5x that is 200 ms of wall time, enough on a loaded machine."""


def short_calot(tmp_path) -> str:
    """workflows/cholecystectomy.yaml with a 2.5 mm / 5 % exposure target and at most 4 iterations,
    a 0.25 s watchdog and no priority change: this machine is shared with other jobs, and the
    50 ms watchdog has its own test (test_dvrk_backend.py), where the pose stops altogether."""
    text = (ROOT / "workflows/cholecystectomy.yaml").read_text()
    text = text.replace("target_depth_mm: 5 ", "target_depth_mm: 2.5 ").replace("exposed_fraction: 0.85", "exposed_fraction: 0.05").replace("max_iterations: 80", "max_iterations: 4")
    text = text.replace("      nice: -10 ", "      nice: 0 ").replace("watchdog_max_age_s: 0.05", "watchdog_max_age_s: 0.25")
    assert "watchdog_max_age_s: 0.25" in text and "nice: 0" in text
    (tmp_path / "lib").mkdir(exist_ok=True)
    (tmp_path / "lib/calot.yaml").write_text((ROOT / "workflows/lib/calot.yaml").read_text())
    path = tmp_path / "calot.yaml"
    path.write_text(text)
    return str(path)


@pytest.fixture
def master(tmp_path):
    require_ros()
    m = Master(tmp_path)
    yield m
    m.stop()


def test_calot_scenario_over_ros(master, tmp_path):
    wf = short_calot(tmp_path)
    truth = tmp_path / "truth.json"
    sim = Sim(master, "--scene", wf, "--rate", RATE, "--truth-out", str(truth), "--nice", "0", log_dir=tmp_path)
    out = tmp_path / "run"
    res = run_spm(master, "run", wf, "--backend", "dvrk", "--out", out, "--yes")  # the dvrk backend asks at hand-overs otherwise
    assert sim.stop() == 0, sim.log()
    assert res.code == 0, res.out + res.err + sim.log()
    summary = json.loads((out / "summary.json").read_text())
    robot = {s["id"]: s for s in summary["subtasks"] if s["type"] != "surgeon"}
    assert summary["backend"] == "dvrk" and robot["retract_gallbladder"]["status"] == "succeeded"
    assert robot["dissect_calot_triangle"]["status"] == "succeeded" and robot["dissect_calot_triangle"]["iterations"] >= 1
    ev = events(out)
    backend = next(e for e in ev if e["type"] == "backend")
    assert {"simulated-time", "simulator-truth"} <= set(backend["capabilities"])
    commands = [e for e in ev if e["type"] == "command"]
    assert {c["arm"] for c in commands} == {"psm1", "psm2"}
    assert any(c["command"] == "jaw.move_jp" and c["arm"] == "psm1" for c in commands)
    measured = [e for e in ev if e["type"] == "measured" and "error_mm" in e]
    assert measured and max(m["error_mm"] for m in measured) < 1.0  # every move ended within the goal tolerance
    captures = [e for e in ev if e["type"] == "capture"]
    assert captures and all(c["shape"] == [480, 640, 3] for c in captures)
    doc = json.loads(truth.read_text())
    psm1_dissections = [d for d in doc["dissections"] if d["arm"] == "psm1"]
    assert len(psm1_dissections) >= robot["dissect_calot_triangle"]["iterations"] >= 1  # the simulated jaws dissected the phantom
    assert doc["exposure"]["3"] > 0.0 and doc["frames"] > len(captures)
    assert doc["arms"]["psm2"]["move_commands"] > 0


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
          - open_jaw: {angle_deg: 45}
          - pull_out: {distance_mm: 6, speed_mm_s: 5}
          - close_jaw: {}
          - retreat: {speed_mm_s: 20}
"""


def two_arm(tmp_path, options: str) -> str:
    setup = SETUP.replace("backend: dry-run", "backend: dvrk") + f"  backends:\n    dvrk: {{watchdog_max_age_s: 0.25, {options}}}\n"
    path = tmp_path / "wf.yaml"
    path.write_text(workflow(TWO_ARM, setup))
    return str(path)


def test_fault_mid_run_takes_the_fault_path(master, tmp_path):
    path = two_arm(tmp_path, "home: false")
    commands = ("/PSM1/servo_cp", "/PSM1/move_cp", "/PSM1/jaw/servo_jp", "/PSM1/jaw/move_jp")
    listener = Listener(master, dict(zip(commands, ("pose", "pose", "joints", "joints")), **{"/PSM1/hold": "empty"}), tmp_path)
    out = tmp_path / "run"
    try:
        sim = Sim(master, "--arms", "PSM1,PSM2", "--rate", RATE, "--fault", "psm1:fault@2", "--nice", "0", log_dir=tmp_path)
        listener.wait_ready()
        res = run_spm(master, "run", path, "--out", out)
    finally:
        heard = listener.stop()
    assert sim.stop() == 0
    assert res.code == 1, res.out + res.err
    assert "Traceback" not in res.out + res.err
    summary = json.loads((out / "summary.json").read_text())
    probe = next(s for s in summary["subtasks"] if s["id"] == "probe")
    assert probe["status"] == "failed" and re.search(r"FAULT|simulated fault", probe["reason"])
    assert "safe stop incomplete" in probe["reason"]  # psm1 is in FAULT: its safe stop cannot move it
    ev = events(out)
    assert {"psm1", "psm2"} <= {e["arm"] for e in ev if e["type"] == "safe_stop"}
    psm2 = [e for e in ev if e["type"] == "command" and e["arm"] == "psm2" and e.get("primitive") == "safe_stop"]
    assert any(c["step"] == "retreat" for c in psm2)  # psm2 released the tissue and retreated
    psm1_after = [e for e in ev if e["type"] == "command" and e["arm"] == "psm1" and e.get("primitive") == "safe_stop"]
    assert psm1_after == []  # nothing was commanded to the faulted arm
    # ... and nothing reached its topics: the FAULT came with its 2nd move command (penetrate's
    # move_cp); the safe stop may only hold an arm in FAULT. Stamps: the run's ROS time.
    moves = [h for h in heard if h["topic"] == "/PSM1/move_cp"]
    assert len(moves) == 2, [h["topic"] for h in heard]
    fault = moves[1]
    assert len([h for h in heard if h["topic"] == "/PSM1/servo_cp"]) > 10  # the listener heard the streams before it
    sent_after = [h for h in heard if h["topic"] in commands and h["stamp"] > fault["stamp"]]
    assert sent_after == []
    assert any(h["topic"] == "/PSM1/hold" and h["wall"] > fault["wall"] for h in heard)  # the safe stop held it


def test_dvrk_2_1_transform_stamped(master, tmp_path):
    path = two_arm(tmp_path, 'dvrk_version: "2.1", home: true')
    sim = Sim(master, "--arms", "PSM1,PSM2", "--dvrk-version", "2.1", "--disabled", "--rate", RATE, "--nice", "0", log_dir=tmp_path)
    res = run_spm(master, "run", path, "--out", tmp_path / "run")
    log = sim.stop() == 0 and sim.log()
    assert res.code == 0, res.out + res.err
    assert "TransformStamped" in log
    summary = json.loads((tmp_path / "run/summary.json").read_text())
    assert [s["status"] for s in summary["subtasks"]] == ["succeeded", "succeeded"]


def test_no_master_is_a_clear_error(tmp_path):
    require_ros()
    port = free_port()

    class Nowhere:
        uri = f"http://127.0.0.1:{port}"

        def env(self):
            return {"ROS_MASTER_URI": self.uri}

    res = run_spm(Nowhere(), "run", ROOT / "workflows/cholecystectomy.yaml", "--backend", "dvrk", "--out", tmp_path / "run")
    assert res.code == 1
    assert f"no ROS master reachable at http://127.0.0.1:{port}" in res.out + res.err
    assert "Traceback" not in res.out + res.err
    res = run_spm(Nowhere(), "dvrk-sim")
    assert res.code == 2 and "no ROS master reachable" in res.err
