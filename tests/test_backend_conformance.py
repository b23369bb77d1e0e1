"""spm.testing.backend_conformance over the three backends (the dry run and PyBullet in this
process, the dVRK in a process of its own against ``spm dvrk-sim`` on a real ROS master), and over
a backend that breaks the contract in known ways, which it must catch, each with what it saw."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from spm.backend import Capability, JointState, MeasuredPose
from spm.testing.backend_conformance import ConformanceError, Subject, assert_conforms, run_conformance

WORKFLOW = ROOT / "workflows" / "cholecystectomy.yaml"
EVERY_CHECK = [
    "plugin declaration", "plugin optional protocols", "create() and start() give the required members", "create() and start() move nothing",
    "capabilities", "optional protocols",
    "arm psm1", "jaw of psm1", "arm psm2", "jaw of psm2", "camera stereo", "unreachable goal (psm1)", "stop() is idempotent",
]


def _by_name(results) -> dict:
    return {r.name: r for r in results}


def test_the_dry_run_conforms():
    results = _by_name(assert_conforms(Subject.from_workflow(WORKFLOW)))
    assert list(results) == EVERY_CHECK
    assert results["unreachable goal (psm1)"].detail.startswith("refused: ")
    assert "implements CalibrationSource, SimulatorTruth" == results["optional protocols"].detail
    assert "DrawsToolMarker" in results["plugin optional protocols"].detail


def test_pybullet_conforms():
    import pybullet_support  # noqa: F401 - skips without PyBullet (fails under CI=true)

    results = _by_name(assert_conforms(Subject.from_workflow(WORKFLOW, backend="pybullet")))
    assert list(results) == EVERY_CHECK
    assert results["optional protocols"].detail == "implements CalibrationSource, GraspSensing, SimulatorTruth"
    assert "OpensWindow" in results["plugin optional protocols"].detail
    assert "inverse kinematics" in results["unreachable goal (psm1)"].detail


# ---------------------------------------------------------------------- a backend that breaks it


def _sloppy_plugin():
    """The dry run, broken: psm1 creeps before it is enabled, its jaw reports degrees, and its move
    to an unreachable goal neither arrives nor refuses; psm2 takes speeds in mm/s; the jaws are
    said to sense grasps and cannot; the second stop() raises."""
    import math

    from spm.backend import MoveTimeout, State
    from spm_builtins.backends.dryrun.arm import DryRunArm, DryRunJaw
    from spm_builtins.backends.dryrun.plugin import DryRun, DryRunBackend

    class DegreeJaw(DryRunJaw):
        def measured_js(self):
            js = super().measured_js()
            return JointState((math.degrees(js.position[0]),), js.stamp_s)

    class Never:
        def __init__(self, clock):
            self.clock = clock

        def wait(self, timeout_s):
            self.clock.sleep(timeout_s)
            raise MoveTimeout(f"still on its way after {timeout_s:.1f} s")

    class CreepingArm(DryRunArm):
        def __init__(self, *args):
            super().__init__(*args)
            self.jaw = DegreeJaw(self)

        def measured_cp(self):
            m = super().measured_cp()
            creep = 0.01 * self.clock.now() if self._state == State.DISABLED else 0.0
            return MeasuredPose(m.pose.translated(np.array([0.0, 0.0, creep])), m.stamp_s)

        def move_cp(self, goal, speed_m_s, angular_speed_rad_s=1.0):
            if goal.position[2] > 0:  # behind the RCM
                return Never(self.clock)
            return super().move_cp(goal, speed_m_s, angular_speed_rad_s)

    class MillimetreSpeedArm(DryRunArm):
        def move_cp(self, goal, speed_m_s, angular_speed_rad_s=1.0):
            return super().move_cp(goal, speed_m_s * 1000.0, angular_speed_rad_s)

    class SloppyBackend(DryRunBackend):
        name = "sloppy"
        capabilities = DryRunBackend.capabilities | {Capability.GRASP_SENSING}

        def __init__(self, setup, options, seed, scene):
            super().__init__(setup, options, seed, scene)
            for name, cls in (("psm1", CreepingArm), ("psm2", MillimetreSpeedArm)):
                old = self.arms[name]
                self.arms[name] = cls(name, old.clock, old.faults, old.home_pose, 0.0, old.rng, old.control_period_s)
            self.stopped = False

        def stop(self):
            if self.stopped:
                raise RuntimeError("already stopped")
            self.stopped = True

    class Sloppy(DryRun):
        name = "sloppy"
        summary = "the dry run, broken"
        capabilities = SloppyBackend.capabilities

        def create(self, setup, options, seed, scene):
            return SloppyBackend(setup, options, seed, scene)

    return Sloppy()


def test_the_suite_catches_a_backend_that_breaks_the_contract():
    good = Subject.from_workflow(WORKFLOW)
    subject = Subject(_sloppy_plugin(), good.setup, good.options, good.scene, 0)
    results = _by_name(run_conformance(subject))
    failed = {name: r.detail for name, r in results.items() if not r.passed}
    assert "arm psm1 moved 2.00 mm in 0.2 s without a command" in failed.pop("create() and start() move nothing")
    assert "capability grasp-sensing: the jaw of psm1 (DegreeJaw) is not a spm.backend.GraspSensing" in failed.pop("optional protocols")
    assert "the jaw of psm1: measured_js() reads 17.1887: angles are in rad" == failed.pop("jaw of psm1")
    assert "less than half its 0.500 s (speeds are in m/s, the clock in s)" in failed.pop("arm psm2")
    assert "must raise ArmFault or arrive within" in failed.pop("unreachable goal (psm1)")
    assert "RuntimeError: already stopped" in failed.pop("stop() is idempotent")
    assert failed == {}  # the rest of the dry run still keeps the contract
    assert "jaw of psm2" not in results  # not tried on an arm that failed
    with pytest.raises(ConformanceError, match=r"backend sloppy breaks the contract:\n  create\(\) and start\(\) move nothing: "):
        assert_conforms(subject)


def test_a_plugin_declaration_that_breaks_the_contract_is_caught():
    from spm_builtins.backends.dryrun.plugin import DryRun

    with pytest.raises(ValueError, match=r"Odd.capabilities: unknown capability 'teleportation' \(known: cartesian, jaw, "):
        class Odd(DryRun):  # the class statement is the test
            capabilities = frozenset({"jaw", "teleportation"})

    class OldStyle(DryRun):
        name = "old-style"
        capabilities = frozenset({"jaw", "stereo"})  # plain strings become members

        def create(self, setup, options, seed):
            raise AssertionError("not called")

    assert OldStyle.capabilities == {Capability.JAW, Capability.STEREO}
    good = Subject.from_workflow(WORKFLOW)
    results = run_conformance(Subject(OldStyle(), good.setup, good.options, good.scene))
    assert [(r.name, r.passed) for r in results] == [("plugin declaration", False)]
    assert "create must take (setup, options, seed, scene), positionally" in results[0].detail


def test_the_command_line_names_every_check_and_refuses_a_bad_workflow(tmp_path):
    """``python -m spm.testing.backend_conformance``: exit 0 and one line per check; a bad workflow
    is exit 2 with the file and line."""
    res = subprocess.run([sys.executable, "-m", "spm.testing.backend_conformance", str(WORKFLOW), "--no-unreachable"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    lines = res.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == [f"ok   {name}" for name in EVERY_CHECK if not name.startswith("unreachable")]
    bad = tmp_path / "bad.yaml"
    bad.write_text("spm: 1\nprocedure: {id: p, phases: []}\nsetup: {arms: {psm1: {speed_limits: {linear_mm_s: -1}}}}\n")
    res = subprocess.run([sys.executable, "-m", "spm.testing.backend_conformance", str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and f"{bad}:3:" in res.stderr and "Traceback" not in res.stderr, res.stderr


# ---------------------------------------------------------------------- the dVRK, over ROS


COMMAND_TOPICS = {
    "/PSM1/servo_cp": "pose", "/PSM1/move_cp": "pose", "/PSM1/jaw/servo_jp": "joints", "/PSM1/jaw/move_jp": "joints",
    "/PSM2/servo_cp": "pose", "/PSM2/move_cp": "pose", "/PSM2/jaw/servo_jp": "joints", "/PSM2/jaw/move_jp": "joints",
}


def _dvrk_workflow(tmp_path) -> str:
    """workflows/cholecystectomy.yaml with a 0.25 s watchdog and no priority change (this machine
    is shared; the 50 ms watchdog has its own test in test_dvrk_backend.py)."""
    text = WORKFLOW.read_text().replace("      nice: -10 ", "      nice: 0 ").replace("watchdog_max_age_s: 0.05", "watchdog_max_age_s: 0.25")
    assert "watchdog_max_age_s: 0.25" in text and "nice: 0" in text
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib/calot.yaml").write_text((ROOT / "workflows/lib/calot.yaml").read_text())
    path = tmp_path / "wf.yaml"
    path.write_text(text)
    return str(path)


def test_the_dvrk_conforms_against_the_simulator_over_ros(tmp_path):
    """The suite in a process of its own (one ROS master per process), against ``spm dvrk-sim
    --scene`` (arms, the rendered camera, its truth); a real rospy listener hears that nothing is
    commanded before create() and start() are done, and that the checks' moves were."""
    from dvrk_support import Listener, Master, Sim, require_ros

    require_ros()
    master = Master(tmp_path)
    try:
        wf = _dvrk_workflow(tmp_path)
        listener = Listener(master, COMMAND_TOPICS, tmp_path)
        # at 2x, a move's 1 s timeout margin is 0.5 s of wall time (1/rate s); at 5x it was 0.2 s, missed in a CI run on 2 busy cores
        sim = Sim(master, "--scene", wf, "--rate", "2", "--nice", "0", log_dir=tmp_path)
        listener.wait_ready()
        try:
            env = dict(os.environ, **master.env())
            res = subprocess.run([sys.executable, "-m", "spm.testing.backend_conformance", wf, "--backend", "dvrk", "--json"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        finally:
            heard = listener.stop()
            code = sim.stop()
        assert code == 0, sim.log()
        assert res.returncode == 0, res.stdout + res.stderr + sim.log()
        results = {r["name"]: r for r in json.loads(res.stdout)["results"]}
        assert list(results) == EVERY_CHECK
        assert results["optional protocols"]["detail"] == "implements CalibrationSource, GraspSensing, SafeStopBracketing, SimulatorTruth"
        assert "simulated-time" in results["capabilities"]["detail"] and "simulator-truth" in results["capabilities"]["detail"]
        assert results["unreachable goal (psm1)"]["detail"].startswith("refused: ")
        created = results["create() and start() give the required members"]
        before = [h for h in heard if h["wall"] <= created["ended_s"]]
        assert before == [], before
        moved = {h["topic"] for h in heard if results["arm psm1"]["started_s"] <= h["wall"] <= results["jaw of psm2"]["ended_s"]}
        assert {"/PSM1/move_cp", "/PSM2/move_cp", "/PSM1/jaw/move_jp", "/PSM2/jaw/move_jp"} <= moved
    finally:
        master.stop()
