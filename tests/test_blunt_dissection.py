"""The blunt-dissection subtask in closed loop on the dry-run backend: the Calot-triangle scenario
(workflows/cholecystectomy.yaml) cut down to its one robot phase, with real components (stereo
rendering of the phantom, perception, planning, guarded arms, the engine, the CLI).

Each test writes a small workflow into tmp_path: the scenario's ``setup`` (arms, camera, scene),
``lib/`` copied next to it (the retraction is ``use: lib/calot.yaml#retract_gallbladder``) and a
phase with the retraction and the dissection, whose params are the scenario's.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from conftest import MARK, ROOT, events, marked_line, run_spm

from spm.plan.validate import validate_file
from spm.run.engine import Engine

SCENARIO = ROOT / "workflows" / "cholecystectomy.yaml"
SAFE_MM = [0.0, 0.0, -40.0]
"""psm1's safe pose in the scenario."""


def _scenario() -> tuple[dict, dict]:
    doc = yaml.safe_load(SCENARIO.read_text())
    sub = next(s for ph in doc["procedure"]["phases"] for s in ph["subtasks"] if s.get("type") == "blunt_dissection")
    return doc["setup"], sub["params"]


def workflow_text(
    setup: dict | None = None, params: dict | None = None, retractor: str = "retract_gallbladder", before: str = "",
    retraction: str = "- use: lib/calot.yaml#retract_gallbladder", arm: str = "psm1",
) -> str:
    """The one-phase scenario; ``before`` (YAML items) goes between the retraction and the
    dissection; the ``retractor:`` line carries the ``#!`` marker."""
    base_setup, base_params = _scenario()
    p = {k: v for k, v in {**base_params, **(params or {})}.items() if k != "retractor"}
    lines = "\n".join(f"            {k}: {json.dumps(v)}" for k, v in p.items())
    return (
        "spm: 1\n"
        "procedure:\n"
        "  id: calot\n"
        "  phases:\n"
        "    - id: calot_triangle_dissection\n"
        "      subtasks:\n"
        "        - id: identify_calot\n"
        "          performed_by: surgeon\n"
        f"        {retraction}\n"
        f"{before}"
        "        - id: dissect\n"
        "          type: blunt_dissection\n"
        f"          arm: {arm}\n"
        "          after: [retract_gallbladder]\n"
        "          params:\n"
        f"            retractor: {retractor}  {MARK}\n"
        f"{lines}\n"
        + yaml.safe_dump({"setup": setup or base_setup}, sort_keys=False)
    )


@pytest.fixture
def scenario(tmp_path):
    """Writes a workflow (text) into tmp_path next to a copy of workflows/lib; returns its path."""
    shutil.copytree(ROOT / "workflows" / "lib", tmp_path / "lib")

    def _write(text: str):
        path = tmp_path / "workflow.yaml"
        path.write_text(text)
        return path

    return _write


def setup_with(**changes) -> dict:
    """The scenario's setup with ``changes`` applied: keys are dotted paths (``scene.phantom.texture``)."""
    setup, _ = _scenario()
    for dotted, value in changes.items():
        node = setup
        *path, last = dotted.split(".")
        for key in path:
            node = node.setdefault(key, {})
        node[last] = value
    return setup


def psm1_commands(ev: list[dict]) -> list[dict]:
    return [e for e in ev if e["type"] == "command" and e["arm"] == "psm1"]


def subtask_states(ev: list[dict], sub: str = "dissect") -> list[str]:
    return [e["state"] for e in ev if e["type"] == "state" and e.get("subtask") == sub]


def last_pose(ev: list[dict], arm: str) -> list[float]:
    return [e for e in ev if e["type"] == "measured" and e["arm"] == arm and "pose" in e][-1]["pose"]["position_mm"]


def run_engine(path, out, seed=1, listeners=None):
    engine = Engine(validate_file(path), out, seed=seed, listeners=listeners)
    return engine, engine.run()


# ----------------------------------------------------------------------------- the loop


def test_scenario_runs_to_exposure(scenario, tmp_path):
    out = tmp_path / "run"
    engine, result = run_engine(scenario(workflow_text()), out)
    assert result.exit_code == 0, result.reason
    dissect = next(r for r in result.results if r.id == "dissect")
    assert dissect.status == "succeeded" and dissect.iterations >= 1
    ev = events(out)
    kinds = {e["type"] for e in ev}
    assert {"perception", "target", "iteration"} <= kinds
    iterations = [e for e in ev if e["type"] == "iteration"]
    assert len(iterations) == dissect.iterations
    perceptions = [e for e in ev if e["type"] == "perception"]
    assert len(perceptions) == dissect.iterations + 1 and perceptions[-1]["exposed"] is True
    for e in perceptions:
        assert e["images"] and all((out / rel).is_file() and (out / rel).stat().st_size > 0 for rel in e["images"].values())
    assert ev[-1]["type"] == "run_end" and (out / "summary.json").is_file()
    # ground truth: every jaw opening of psm1 dissected the phantom, on the true line
    phantom, dissections = engine.backend.phantom, [d for d in engine.backend.dissections if d["arm"] == "psm1"]
    assert len(dissections) == dissect.iterations
    offsets = [abs(phantom.line_position(d["tip_camera_mm"])[1]) for d in dissections]
    assert max(offsets) < 2.0, offsets
    assert phantom.exposure_fraction(4.0) > 0.5


def test_perception_refusal_retreats_and_never_penetrates(scenario, tmp_path):
    out = tmp_path / "run"
    res = run_spm("run", scenario(workflow_text(setup_with(**{"scene.phantom.texture": "plain"}))), "--out", out, "--seed", "1", "-q")
    assert res.code == 1, res.out + res.err
    summary = json.loads((out / "summary.json").read_text())
    dissect = next(s for s in summary["subtasks"] if s["id"] == "dissect")
    assert dissect["status"] == "refused" and "perception refused" in dissect["reason"]
    ev = events(out)
    assert subtask_states(ev)[-2:] == ["safe_stop", "refused"]
    assert not any(c.get("primitive") == "penetrate" for c in psm1_commands(ev))
    # the first frame is refused, before psm1's first command: it is still at the safe pose it was
    # homed to (so the record has no measured pose of psm1), and its safe stop finds it safe
    assert psm1_commands(ev) == []
    stops = [e for e in ev if e["type"] == "safe_stop" and e["arm"] == "psm1"]
    assert stops and stops[0]["already_safe"] is True and "perception refused" in stops[0]["reason"]
    assert ev[-1]["type"] == "run_end"


def test_refusal_leaves_the_dissector_at_its_safe_pose(scenario, tmp_path):
    """The same refusal through the Engine API, to read the arm's measured pose from the backend."""
    engine, result = run_engine(scenario(workflow_text(setup_with(**{"scene.phantom.texture": "plain"}))), tmp_path / "run")
    assert result.exit_code == 1 and next(r for r in result.results if r.id == "dissect").status == "refused"
    assert np.allclose(engine.backend.arms["psm1"].measured_cp().pose.position * 1000, SAFE_MM, atol=0.5)
    assert engine.backend.dissections == []


def test_unreachable_target_is_rejected_before_motion(scenario, tmp_path):
    setup = setup_with()
    setup["arms"]["psm1"]["workspace"]["insertion_mm"] = [25, 100]  # the groove is ~120 mm from psm1's RCM
    out = tmp_path / "run"
    _, result = run_engine(scenario(workflow_text(setup)), out)
    assert result.exit_code == 1
    dissect = next(r for r in result.results if r.id == "dissect")
    assert dissect.status == "failed" and "rejected before motion" in dissect.reason, dissect.reason
    ev = events(out)
    assert [e for e in ev if e["type"] == "target"] == []  # no target was accepted
    sent = [c for c in psm1_commands(ev) if c["primitive"] != "safe_stop"]
    assert sent == [], sent  # not even the jaw: the whole iteration is checked before its first command
    assert not any(c["command"] == "move_cp" and c["step"] in ("move_to", "approach") for c in psm1_commands(ev))


# ----------------------------------------------------------------------------- counter-traction


RELEASE_FIRST = """\
        - id: let_go
          type: sequence
          arm: psm2
          after: [retract_gallbladder]
          primitives:
            - release: {}
"""
A_SEQUENCE = """\
        - id: hold_elsewhere
          type: sequence
          arm: psm2
          after: [retract_gallbladder]
          primitives:
            - move_relative: {offset_mm: [0, 0, 5]}
"""


@pytest.mark.parametrize(
    "case, kwargs, words",
    [
        ("unknown", {"retractor": "retract_fundus"}, "needs 'retract_fundus' to be an earlier subtask of this phase that holds the tissue"),
        ("not_a_retraction", {"retractor": "hold_elsewhere", "before": A_SEQUENCE}, "needs 'hold_elsewhere' to be an earlier subtask of this phase that holds the tissue"),
        ("surgeon", {"retractor": "identify_calot"}, "needs 'identify_calot' to be an earlier subtask"),
        ("same_arm", {"retraction": "- use: lib/calot.yaml#retract_gallbladder\n          arm: psm1"}, "holds the tissue with arm 'psm1', the arm this subtask needs"),
        ("released_earlier", {"before": RELEASE_FIRST}, "'retract_gallbladder' no longer holds the tissue here (released earlier in the phase)"),
    ],
)
def test_missing_counter_traction_is_invalid_at_the_retractor_line(scenario, case, kwargs, words):
    text = workflow_text(**kwargs)
    res = run_spm("validate", scenario(text), "--json")
    assert res.code == 2, res.out + res.err
    errors = res.json()["errors"]
    hits = [e for e in errors if words in e["message"]]
    assert hits, errors
    assert hits[0]["line"] == marked_line(text) and hits[0]["loc"].endswith("params.retractor"), hits[0]


def test_tissue_dropped_at_run_time_is_refused_before_motion(scenario, tmp_path):
    """The run-time check behind the static one: if the retractor no longer holds the tissue when
    the dissection starts (here: the grasp is lost between the subtasks), the dissection refuses."""
    engine = None

    def drop_grasp(event):
        if event["type"] == "subtask_start" and event["subtask"] == "dissect":
            engine.arms["psm2"].holding = None

    engine = Engine(validate_file(scenario(workflow_text())), tmp_path / "run", seed=1, listeners=[drop_grasp])
    result = engine.run()
    dissect = next(r for r in result.results if r.id == "dissect")
    assert result.exit_code == 1 and dissect.status == "refused"
    assert "is not holding the tissue" in dissect.reason
    ev = events(tmp_path / "run")
    assert [c for c in psm1_commands(ev) if c["primitive"] != "safe_stop"] == []


# ----------------------------------------------------------------------------- faults


def test_move_timeout_mid_penetration_aborts_through_safe_stop(scenario, tmp_path):
    # psm1's commands in the first iteration: 1 close_jaw, 2 approach, 3 contact, 4 penetrate
    # (the retraction runs on psm2; homing is not a command)
    setup = setup_with(**{"backends.dry-run.faults": [{"kind": "move_timeout", "arm": "psm1", "at_command": 4}]})
    out = tmp_path / "run"
    res = run_spm("run", scenario(workflow_text(setup)), "--out", out, "--seed", "1", "-q")
    assert res.code == 1, res.out + res.err
    summary = json.loads((out / "summary.json").read_text())
    dissect = next(s for s in summary["subtasks"] if s["id"] == "dissect")
    assert summary["status"] == "aborted"
    assert dissect["status"] == "aborted" and "timeout" in dissect["reason"]
    ev = events(out)
    cmds = psm1_commands(ev)
    assert [c["primitive"] for c in cmds[:4]] == ["close_jaw", "move_to", "move_to", "penetrate"]
    assert subtask_states(ev)[-3:] == ["penetrate", "safe_stop", "aborted"]
    # the safe stop: jaws closed, out along the tool axis, back to the safe pose
    stop = [c for c in cmds if c["primitive"] == "safe_stop"]
    assert [(c["command"], c["step"]) for c in stop] == [("jaw.move_jp", "safe_stop_jaw"), ("move_cp", "withdraw"), ("move_cp", "retreat")]
    assert stop[0]["jaw_deg"] == 0.0
    penetrate = cmds[3]["target"]
    axis = np.asarray(penetrate["tool_axis"])
    back = np.asarray(stop[1]["target"]["position_mm"]) - np.asarray(penetrate["position_mm"])
    along = float(back @ axis)
    # stalled half-way into the 3 mm push, then withdraw_mm 10 back along the axis: -11.5 mm
    assert along == pytest.approx(-11.5, abs=0.3)
    assert np.linalg.norm(back - along * axis) < 0.3
    assert np.allclose(stop[1]["target"]["tool_axis"], axis, atol=1e-4)
    assert np.allclose(stop[2]["target"]["position_mm"], SAFE_MM, atol=1e-6)
    assert np.allclose(last_pose(ev, "psm1"), SAFE_MM, atol=0.5)
    safe = next(e for e in ev if e["type"] == "safe_stop" and e["arm"] == "psm1")
    assert safe["jaw"] == "close" and "timeout" in safe["reason"]
    assert not [e for e in ev if e["type"] == "iteration"]  # the interrupted iteration is not counted as done
    assert ev[-1]["type"] == "run_end" and ev[-1]["status"] == "aborted"


def test_ctrl_c_during_the_loop_stops_safely(scenario, tmp_path):
    path = scenario(workflow_text())
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "spm.cli.main", "run", str(path), "--out", str(out), "--seed", "1", "-q"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        seen = None
        while seen is None and time.monotonic() < deadline and proc.poll() is None:
            if (out / "events.jsonl").exists():
                for line in (out / "events.jsonl").read_text().splitlines():
                    if '"type": "target"' in line or '"type": "iteration"' in line:
                        seen = line
                        break
            time.sleep(0.02)
        assert seen is not None, "no target or iteration event before the run ended"
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 130, proc.stderr.read()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "aborted" and "interrupted" in summary["reason"]
    # the dissection is listed as aborted, unless SIGINT landed between two ticks of its machine:
    # then it is missing (see test_interrupt_between_ticks_still_ends_the_subtask)
    for sub in summary["subtasks"]:
        if sub["id"] == "dissect":
            assert sub["status"] == "aborted" and "interrupted" in sub["reason"]
    ev = events(out)
    stops = [e for e in ev if e["type"] == "safe_stop" and e["arm"] == "psm1"]
    assert stops and "interrupted" in stops[0]["reason"]
    if any(e["type"] == "measured" and e["arm"] == "psm1" and "pose" in e for e in ev):
        assert np.allclose(last_pose(ev, "psm1"), SAFE_MM, atol=0.5)
    else:  # SIGINT landed between the target and psm1's first move: it never left its safe pose
        assert not [e for e in psm1_commands(ev) if e["command"] == "move_cp"]
    assert ev[-1]["type"] == "run_end"


def test_interrupt_between_ticks_still_ends_the_subtask(scenario, tmp_path):
    """SIGINT arrives at any bytecode; here deterministically while the engine records a state
    change of the dissection (in a listener, outside the state handler). The arms are still
    stopped safely and the record ends the subtask through safe_stop as aborted."""
    fired = []

    def interrupt(event):
        if event["type"] == "state" and event.get("subtask") == "dissect" and event.get("state") == "penetrate" and not fired:
            fired.append(event["seq"])
            raise KeyboardInterrupt

    out = tmp_path / "run"
    _, result = run_engine(scenario(workflow_text()), out, listeners=[interrupt])
    assert result.exit_code == 130 and fired
    ev = events(out)
    assert np.allclose(last_pose(ev, "psm1"), SAFE_MM, atol=0.5)
    summary = json.loads((out / "summary.json").read_text())
    assert "dissect" in [s["id"] for s in summary["subtasks"]]
    assert subtask_states(ev)[-2:] == ["safe_stop", "aborted"]


# ----------------------------------------------------------------------------- describe


def test_describe_shows_the_state_machine():
    res = run_spm("describe", "blunt_dissection", "--json")
    assert res.code == 0, res.err
    diagram = res.json()["state_machine"]
    assert "stateDiagram-v2" in diagram
    for state in ("capture", "locate", "approach", "penetrate", "open_jaws", "pull_out", "close_jaws", "retreat", "check_exposed", "done", "refused", "fault", "aborted", "safe_stop"):
        assert f'state "{state}" as {state}' in diagram, state
    for edge in ("retreat --> capture", "capture --> check_exposed", "check_exposed --> locate", "check_exposed --> done", "locate --> approach", "penetrate --> safe_stop"):
        assert edge in diagram, edge
