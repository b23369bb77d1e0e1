"""Validation checks every value the run will use (issue 15): a plan that validates cannot fail at
run time for a reason validation could have seen.

Each bad value is written on the line marked ``#!``; ``spm validate --json`` must exit 2 with an
error at that line whose ``loc`` names the field and whose message names the problem. The safe stop
of every arm is planned from its safe pose and from every planned waypoint, and checked. A workflow
that validates, with each dry-run fault injected, ends with every arm safe.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import ROOT, SEQUENCE, SETUP, events, marked_line, run_spm, workflow

CHOLECYSTECTOMY = (ROOT / "workflows" / "cholecystectomy.yaml").read_text()


@pytest.fixture
def library(tmp_path):
    """The workflow's folder holds lib/calot.yaml, which the cholecystectomy uses."""
    shutil.copytree(ROOT / "workflows" / "lib", tmp_path / "lib")
    return tmp_path


def mutated(old: str, new: str, text: str = CHOLECYSTECTOMY) -> str:
    """``text`` with its one ``old`` replaced by ``new`` (which carries the ``#!`` marker)."""
    assert text.count(old) == 1, old
    return text.replace(old, new)


def refused(write, text: str, loc: str, *words: str, backend: str | None = None) -> dict:
    """Validate ``text`` (on ``backend``, default its own): exit 2, and an error at the marked line
    whose loc is ``loc`` and whose message contains every one of ``words``. Returns that error."""
    res = run_spm("validate", "--json", write(text), *(("--backend", backend) if backend else ()))
    assert res.code == 2, res.out + res.err
    assert "Traceback" not in res.err and "internal error" not in res.err, res.err
    errors = res.json()["errors"]
    at_loc = [e for e in errors if e["loc"] == loc]
    assert at_loc, json.dumps(errors, indent=1)
    error = at_loc[0]
    assert error["line"] == marked_line(text), (error, marked_line(text))
    assert all(w in error["message"] for w in words), error["message"]
    return error


def test_the_shipped_workflow_still_validates(library, write):
    res = run_spm("validate", "-q", write(CHOLECYSTECTOMY))
    assert res.code == 0, res.err


# ------------------------------------------------------------------ the arms' jaw angles
RETRACTOR_SAFE_STOP = "      safe_stop: {jaw: open, retreat: true, speed_mm_s: 10}\n"


def test_a_safe_stop_jaw_angle_beyond_the_jaw_range(library, write):
    """At run time, after a camera fault, the retractor's safe stop would be refused at the jaw and
    psm2 would retreat still holding the tissue."""
    text = mutated(RETRACTOR_SAFE_STOP, "      safe_stop: {jaw: open, jaw_open_deg: 500, retreat: true, speed_mm_s: 10}  #!\n")
    error = refused(write, text, "setup.arms.psm2.safe_stop.jaw_open_deg", "safe stop of psm2", "jaw angle 500.0 deg outside [-40.0, 80.0] deg")
    assert "refused at run time" in error["message"]


def test_a_safe_stop_jaw_angle_just_beyond_the_range_of_a_custom_jaw(write):
    setup = SETUP.replace(
        "      safe_pose: {position_mm: [0, 0, -40]}\n    psm2:",
        "      jaw: {min_deg: -10, max_deg: 20}\n      safe_pose: {position_mm: [0, 0, -40]}\n      safe_stop: {jaw_open_deg: 25}  #!\n    psm2:",
    )
    text = workflow("id: p\nphases: [{id: a, subtasks: [{id: s, performed_by: surgeon}]}]", setup)
    refused(write, text, "setup.arms.psm1.safe_stop.jaw_open_deg", "jaw angle 25.0 deg outside [-10.0, 20.0] deg")


def test_a_safe_pose_jaw_angle_beyond_the_jaw_range(library, write):
    old = "      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}\n      safe_stop: {jaw: open"
    text = mutated(old, "      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 95}  #!\n      safe_stop: {jaw: open")
    refused(write, text, "setup.arms.psm2.safe_pose.jaw_deg", "safe_pose.jaw_deg 95", "outside the jaw's range [-40, 80] deg")


def test_a_grasp_angle_beyond_the_jaw_range(write):
    setup = SETUP.replace(
        "      safe_pose: {position_mm: [0, 0, -40]}\n    psm2:",
        "      jaw: {min_deg: -10, max_deg: 20, grasp_deg: -30}  #!\n      safe_pose: {position_mm: [0, 0, -40]}\n    psm2:",
    )
    text = workflow("id: p\nphases: [{id: a, subtasks: [{id: s, performed_by: surgeon}]}]", setup)
    refused(write, text, "setup.arms.psm1.jaw.grasp_deg", "grasp_deg -30 is outside the jaw's range [-10, 20] deg")


# ------------------------------------------------------------------ the fault list
FAULTS_AT = "      tracking_noise_mm: 0.05\n"


@pytest.mark.parametrize(
    "fault, loc, words",
    [
        ("{kind: arm_fault, arm: psm9, at_command: 3}", "faults[0].arm", ("unknown arm 'psm9'", "never fires")),
        ("{kind: camera_no_frame, camera: left, at_command: 2}", "faults[0].camera", ("unknown camera 'left'", "known: stereo", "never fires")),
        ("{kind: camera_no_frame, arm: psm1}", "faults[0].arm", ("camera_no_frame fault", "takes no 'arm'")),
        ("{kind: move_timeout, camera: stereo}", "faults[0].camera", ("move_timeout fault", "takes no 'camera'")),
    ],
)
def test_a_dry_run_fault_on_a_device_that_does_not_exist(library, write, fault, loc, words):
    """Such a fault silently never fired: the run a user meant to test the safe stop with never faulted."""
    text = mutated(FAULTS_AT, FAULTS_AT + f"      faults: [{fault}]  #!\n")
    refused(write, text, "setup.backends.dry-run." + loc, *words)


def test_dvrk_options_for_an_arm_the_setup_does_not_have(library, write):
    """The real psm1 would be left on the default namespace."""
    text = mutated("        psm1: {namespace: /PSM1}\n", "        psm7: {namespace: /PSM1}  #!\n")
    refused(write, text, "setup.backends.dvrk.arms.psm7", "unknown arm 'psm7'", "not in setup.arms", backend="dvrk")


# ------------------------------------------------------------------ the arms against the simulated arm
@pytest.mark.parametrize("backend, name", [(None, "dry-run PSM"), ("pybullet", "PyBullet PSM")])
def test_a_workspace_beyond_the_simulated_arm(library, write, backend, name):
    """Validation would pass a move to 250 mm of insertion that the simulated PSM refuses."""
    old = "        insertion_mm: [25, 200]\n      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}\n      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}\n      safe_stop: {jaw: close"
    text = mutated(old, old.replace("[25, 200]", "[25, 300]  #!"))
    refused(write, text, "setup.arms.psm1.workspace.insertion_mm", f"[25, 300] mm reaches beyond the {name}'s joint limits [0.0, 240.0] mm", backend=backend)


def test_a_jaw_range_beyond_the_simulated_arm(library, write):
    old = "      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}\n      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}\n      safe_stop: {jaw: open"
    text = mutated(old, "      jaw: {min_deg: -40, max_deg: 95}  #!\n" + old)
    refused(write, text, "setup.arms.psm2.jaw.max_deg", "[-40, 95] deg reaches beyond the dry-run PSM's joint limits [-40.0, 80.0] deg")


# ------------------------------------------------------------------ the camera model
CAMERA = "      image_size_px: [640, 480]\n      focal_px: 1200\n      baseline_mm: 50\n"


@pytest.mark.parametrize(
    "camera, loc, words",
    [
        ("      image_size_px: [100000000, 100000000]  #!\n      focal_px: 1200\n      baseline_mm: 50\n", "image_size_px[0]", ("less than or equal to 8192",)),
        ("      image_size_px: [2, 2]  #!\n      focal_px: 1200\n      baseline_mm: 50\n", "image_size_px[0]", ("greater than or equal to 16",)),
        ("      image_size_px: [640, 480]\n      focal_px: 1e-300  #!\n      baseline_mm: 50\n", "focal_px", ("focal_px 1e-300", "field of view of 180 deg", "between 1 and 170 deg")),
        ("      image_size_px: [640, 480]\n      focal_px: 1e300  #!\n      baseline_mm: 50\n", "focal_px", ("field of view of",)),
        ("      image_size_px: [640, 480]\n      focal_px: 1200\n      baseline_mm: 1e300  #!\n", "baseline_mm", ("less than or equal to 1000",)),
        ("      image_size_px: [640, 480]\n      focal_px: 1200\n      baseline_mm: 1e-300  #!\n", "baseline_mm", ("greater than or equal to 0.1",)),
    ],
)
def test_an_implausible_camera_model(library, write, camera, loc, words):
    refused(write, mutated(CAMERA, camera), "setup.cameras.stereo." + loc, *words)


def test_a_calibration_file_of_an_implausible_camera(write, tmp_path):
    """The camera model a calibration file describes is checked as the setup's own is."""
    K = "[[1.0e-300, 0, 159.5], [0, 1.0e-300, 119.5], [0, 0, 1]]"
    (tmp_path / "calib.yaml").write_text(f"image_size: [320, 240]\nleft: {{K: {K}}}\nright: {{K: {K}}}\nR: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nT_mm: [-5, 0, 0]\n")
    setup = SETUP.replace("baseline_mm: 5}", "baseline_mm: 5, calibration: calib.yaml}  #!")
    text = workflow("id: p\nphases: [{id: a, subtasks: [{id: s, performed_by: surgeon}]}]", setup)
    refused(write, text, "setup.cameras.stereo.calibration", "calib.yaml", "field of view")


# ------------------------------------------------------------------ hand-eye files
@pytest.mark.parametrize(
    "content, words",
    [
        ("R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nt_mm: [.nan, 0, 0]\n", ("he.yaml", "t_mm must be 3 finite numbers")),
        ("R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nt_mm: [1e300, 0, 0]\n", ("he.yaml", "t_mm", "at most 10000 mm")),
        ("R: [[.nan, 0, 0], [0, 1, 0], [0, 0, 1]]\nt_mm: [0, 0, 0]\n", ("he.yaml", "R must be a 3x3 rotation")),
    ],
)
def test_a_hand_eye_file_whose_numbers_are_unusable(library, write, tmp_path, content, words):
    (tmp_path / "he.yaml").write_text(content)
    text = mutated("  backend: dry-run\n", "  backend: dry-run\n  hand_eye: {psm1: he.yaml}  #!\n")
    refused(write, text, "setup.hand_eye.psm1", *words)


# ------------------------------------------------------------------ the scene
def test_an_arm_mounted_1e300_mm_away(library, write):
    text = mutated("      psm1: {position_mm: [45, -30, 230], rpy_deg: [180, 0, 0]}\n", "      psm1: {position_mm: [1e300, -30, 230], rpy_deg: [180, 0, 0]}  #!\n")
    refused(write, text, "setup.scene.arms.psm1.position_mm[0]", "less than or equal to 5000")


def test_a_mount_of_an_arm_the_setup_does_not_have(library, write):
    text = mutated("      psm2: {position_mm: [-55, -30, 240], rpy_deg: [180, 0, 0]}\n", "      psm3: {position_mm: [-55, -30, 240], rpy_deg: [180, 0, 0]}  #!\n")
    refused(write, text, "setup.scene.arms.psm3", "a mount for unknown arm 'psm3'")


def test_a_tool_marker_on_an_arm_the_setup_does_not_have(library, write):
    """The dry run refused it only when the backend was created."""
    text = mutated("  scene:                       # what the simulated camera sees, and where the arms stand\n",
                   "  scene:                       # what the simulated camera sees, and where the arms stand\n    tool_marker: {arm: psm3}  #!\n")
    refused(write, text, "setup.scene.tool_marker.arm", "unknown arm 'psm3'")


def test_a_negative_scene_seed(library, write):
    text = mutated("      seed: 7\n", "      seed: -5  #!\n")
    refused(write, text, "setup.scene.phantom.seed", "greater than or equal to 0")


# ------------------------------------------------------------------ the dissection line
LINE = "            line: {start_px: [219, 241], end_px: [420, 238]}   # as the surgeon drew it\n"


@pytest.mark.parametrize(
    "line, words",
    [
        ("{start_px: [0, 241], end_px: [420, 238]}", ("the band the profile is read in, 29.5 px either side of the line", "leaves the 640x480 image")),
        ("{start_px: [219, 465], end_px: [420, 465]}", ("the band the profile is read in", "leaves the 640x480 image")),
        ("{start_px: [100, 241], end_px: [420, 238]}", ("line.start_px at x = 100 px", "143 px to the left in the right image", "no depth in the range is seen by both cameras")),
        ("{start_px: [-3, 241], end_px: [420, 238]}", ("line.start_px [-3, 241] is outside the 640x480 image",)),
    ],
)
def test_a_line_without_room_for_the_search_window(library, write, line, words):
    """A line that starts at x = 0 validated, then failed at run time as "internal error in subtask plugin"."""
    text = mutated(LINE, f"            line: {line}  #!\n")
    refused(write, text, "procedure.phases[1].subtasks[2].params.line", *words)


def test_a_depth_range_too_near_for_the_rig(library, write):
    text = mutated("            depth_range_mm: [290, 420]\n", "            depth_range_mm: [50, 420]  #!\n")
    refused(write, text, "procedure.phases[1].subtasks[2].params.depth_range_mm", "1200 px apart in the two images", "reaches beyond the 640 px wide image")


def test_a_depth_range_that_starts_at_1e_300_mm(library, write):
    """f B / 1e-300 is no search range (it overflowed at run time)."""
    text = mutated("            depth_range_mm: [290, 420]\n", "            depth_range_mm: [1e-300, 420]  #!\n")
    refused(write, text, "procedure.phases[1].subtasks[2].params.depth_range_mm", "need 1 <= near < far <= 10000 mm")


def test_an_approach_offset_longer_than_the_workspace_is_wide(library, write):
    """Every iteration's approach pose would be refused before motion, at run time."""
    text = mutated("            approach_offset_mm: 40\n", "            approach_offset_mm: 450  #!\n")
    refused(write, text, "procedure.phases[1].subtasks[2].params.approach_offset_mm", "approach_offset_mm 450 is more than the workspace of psm1 is wide (2 x 200 mm")


def test_a_grasp_point_of_minus_1e308(library, write):
    """It passed as finite and divided by zero in the planner (exit 3)."""
    text = mutated("        - use: lib/calot.yaml#retract_gallbladder\n", "        - use: lib/calot.yaml#retract_gallbladder\n          with: {grasp_point_mm: [45, -15, -1e308]}  #!\n")
    res = run_spm("validate", "--json", write(text))
    assert res.code == 2, res.out + res.err
    errors = res.json()["errors"]
    assert all(e["line"] == marked_line(text) and e["loc"].startswith("procedure.phases[1].subtasks[1].params.grasp_point_mm") for e in errors), errors
    assert any("-1e+308 is beyond 1e+06 in magnitude" in e["message"] for e in errors), errors
    assert not any("holds the tissue" in e["message"] for e in errors), errors  # not again for the retractor it no longer is


# ------------------------------------------------------------------ the safe stop, planned and checked
PSM1_SAFE_POSE = "      safe_pose: {position_mm: [0, 0, -40]}\n    psm2:"


def sequence(*primitives: str, psm1: str = "") -> str:
    """A one-subtask workflow: ``primitives`` on psm1, whose setup gets the lines ``psm1`` after its safe pose."""
    body = SEQUENCE.format(primitives="\n".join(f"          - {p}" for p in primitives))
    return workflow(body, SETUP.replace(PSM1_SAFE_POSE, PSM1_SAFE_POSE.replace("\n    psm2:", "\n" + psm1 + "    psm2:")))


def test_a_safe_stop_withdraw_that_leaves_the_workspace_from_a_planned_waypoint(write):
    """From [0, 0, -30] (30 mm of insertion) a 10 mm withdraw goes to 20 mm, below the 25 mm
    minimum: the guarded arm would refuse it after a fault there."""
    text = sequence("move_to: {position_mm: [0, 0, -100], speed_mm_s: 20}", "move_to: {position_mm: [0, 0, -30], speed_mm_s: 20}",
                    psm1="      safe_stop: {jaw: close, withdraw_mm: 10}  #!\n")
    error = refused(write, text, "setup.arms.psm1.safe_stop.withdraw_mm", "safe stop of psm1 from waypoint 1 (move_to) of procedure.phases[0].subtasks[0].primitives[1].move_to",
                    "withdraw:", "insertion", "outside [25.0, 200.0] mm")
    assert "other planned pose" not in error["message"]  # the safe pose and [0, 0, -100] are fine


def test_a_safe_stop_withdraw_that_leaves_the_workspace_from_the_safe_pose(write):
    """A fault on the very first command safe-stops the arm at its safe pose (in FAULT: not already safe)."""
    limits = "      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}\n      safe_pose: {position_mm: [0, 0, -40]}\n"
    setup = SETUP.replace("      workspace: {yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [25, 200]}\n" + limits + "    psm2:",
                          "      workspace: {yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [35, 200]}\n" + limits + "      safe_stop: {withdraw_mm: 8}  #!\n    psm2:")
    text = workflow("id: p\nphases: [{id: a, subtasks: [{id: s, performed_by: surgeon}]}]", setup)
    refused(write, text, "setup.arms.psm1.safe_stop.withdraw_mm", "safe stop of psm1 from its safe pose", "insertion 34.0 mm outside [35.0, 200.0] mm")


def test_a_safe_stop_retreat_whose_path_leaves_the_workspace(write):
    """The straight retreat from [-24, 0, -20] to the safe pose [24, 0, -20] passes 20 mm from the
    RCM, inside the 25 mm minimum insertion; the sequence itself never takes that path."""
    setup = SETUP.replace("      safe_pose: {position_mm: [0, 0, -40]}\n    psm2:", "      safe_pose: {position_mm: [24, 0, -20]}\n      safe_stop: {jaw: keep, retreat: true}  #!\n    psm2:")
    text = workflow(SEQUENCE.format(primitives="          - move_to: {position_mm: [0, 0, -100], speed_mm_s: 20}\n          - move_to: {position_mm: [-24, 0, -20], speed_mm_s: 20}"), setup)
    refused(write, text, "setup.arms.psm1.safe_stop.retreat", "safe stop of psm1 from waypoint 1 (move_to) of procedure.phases[0].subtasks[0].primitives[1].move_to", "retreat:", "insertion")


def test_a_safe_stop_too_slow_for_the_move_timeout(write):
    text = sequence("move_to: {position_mm: [0, 0, -110], speed_mm_s: 20}", "move_to: {position_mm: [0, 0, -150], speed_mm_s: 20}",
                    psm1="      safe_stop: {speed_mm_s: 1}  #!\n")
    error = refused(
        write, text, "setup.arms.psm1.safe_stop.speed_mm_s", "safe stop of psm1 from waypoint 1 (move_to)", "(and from 1 other planned pose)", "retreat:",
        "longer than move_timeout_s 30.0 s",
    )
    assert "the move takes 70.0 s" in error["message"]  # the first pose it starts from: [0, 0, -110]


def test_one_error_per_safe_stop_step_however_many_waypoints_break_it(write):
    moves = [f"move_to: {{position_mm: [0, 0, -{depth}], speed_mm_s: 20}}" for depth in (100, 110, 120, 130, 140)]
    text = sequence(*moves, psm1="      safe_stop: {speed_mm_s: 1}  #!\n")
    res = run_spm("validate", "--json", write(text))
    errors = res.json()["errors"]
    assert res.code == 2 and len(errors) == 1 and "(and from 4 other planned poses)" in errors[0]["message"], errors


# ------------------------------------------------------------------ faults injected: a safe state
@pytest.mark.parametrize(
    "fault",
    [
        "{kind: camera_no_frame, camera: stereo, at_command: 2}",
        "{kind: move_timeout, arm: psm1, at_command: 4}",
        "{kind: goal_refused, arm: psm1, at_command: 2}",
    ],
)
def test_a_workflow_that_validates_with_a_fault_injected_ends_safe(library, write, tmp_path, fault):
    """The cholecystectomy validates with the fault; the run stops at the fault (exit 1) and every
    arm goes through a complete safe stop: the retractor lets go of the tissue (jaw opened) and
    both end at their safe pose."""
    path = write(mutated(FAULTS_AT, FAULTS_AT + f"      faults: [{fault}]\n"))
    assert run_spm("validate", "-q", path).code == 0
    out = tmp_path / "run"
    res = run_spm("run", path, "--out", out, "-q", "--seed", "1")
    assert res.code == 1, res.out + res.err
    ev = events(out)
    assert ev[-1]["type"] == "run_end" and ev[-1]["status"] in ("failed", "aborted")
    assert not [e for e in ev if e["type"] == "fault" and "safe stop incomplete" in str(e.get("reason"))], [e for e in ev if e["type"] == "fault"]
    for arm in ("psm1", "psm2"):  # at the safe pose: measured there last, or never moved from it
        last = [e for e in ev if e["type"] == "measured" and e["arm"] == arm and "pose" in e]
        stops = [e for e in ev if e["type"] == "safe_stop" and e["arm"] == arm]
        assert stops, f"{arm} had no safe stop"
        if last:
            assert np.allclose(last[-1]["pose"]["position_mm"], [0, 0, -40], atol=0.5), (arm, last[-1])
        else:
            assert all(e.get("already_safe") for e in stops), stops
    released = [e for e in ev if e["type"] == "command" and e["arm"] == "psm2" and e["primitive"] == "safe_stop" and e["command"] == "jaw.move_jp"]
    assert released and released[0]["release"] and released[0]["jaw_deg"] == pytest.approx(30.0), released
    summary = json.loads((out / "summary.json").read_text())
    assert "safe stop incomplete" not in json.dumps(summary)
