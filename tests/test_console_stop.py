"""The operator's stop takes effect during a motion, not only between motion steps, and the dry
run's clock can be paced against the wall (``setup.backends.dry-run.real_time_factor``).

The stop is given deterministically: a listener of the run record calls the operator's stop the
moment the penetrate command is recorded (before the arm is sent the move), so the stop lands while
that move is in progress; the real engine, guarded arm and dry-run backend do the rest."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import SETUP, TWO_ARM, events, workflow

from spm.console.operator import Operator
from spm.geometry import Pose
from spm.plan.validate import validate_file
from spm.run.engine import Engine
from spm_builtins.backends.dryrun.arm import DryRunArm
from spm_builtins.backends.dryrun.clock import SimClock
from spm_builtins.backends.dryrun.faults import FaultBook


def _stop_on(operator: Operator, step: str):
    """A record listener: the operator presses stop when the command of ``step`` is recorded."""

    def listen(event: dict) -> None:
        if event["type"] == "command" and event.get("step") == step and operator.stop_reason is None:
            operator.command("stop", "page-test")

    return listen


def _run_stopped_in(step: str, tmp_path, setup: str = SETUP):
    path = tmp_path / "workflow.yaml"
    path.write_text(workflow(TWO_ARM, setup))
    operator = Operator()
    result = Engine(validate_file(path), tmp_path / "run", seed=1, operator=operator, listeners=[_stop_on(operator, step)]).run()
    return result, events(tmp_path / "run")


def test_stop_during_the_penetrate_move_holds_the_arm_there_and_runs_the_safe_stop(tmp_path):
    result, evs = _run_stopped_in("penetrate", tmp_path)
    assert result.status == "aborted" and result.exit_code == 1
    command = next(e for e in evs if e["type"] == "command" and e.get("step") == "penetrate")
    after = [e for e in evs if e["seq"] > command["seq"]]
    assert after[0]["type"] != "measured", "the penetrate move completed: the stop did not interrupt it"
    interrupted = next(e for e in after if e["type"] == "motion_interrupted")
    stop = next(e for e in after if e["type"] == "operator")
    assert stop["action"] == "stop" and stop["who"] == "page-test" and stop["seq"] < interrupted["seq"]
    assert interrupted["arm"] == "psm1" and interrupted["step"] == "penetrate" and "stopped by the operator" in interrupted["reason"]
    assert not any(e["type"] == "measured" and e.get("arm") == "psm1" and e["seq"] < interrupted["seq"] for e in after)
    # the arm stopped part-way along the 3 mm: it had moved, and was short of the target
    start = np.array(next(e for e in reversed(evs[: evs.index(command)]) if e["type"] == "measured" and e.get("arm") == "psm1")["pose"]["position_mm"])
    target = np.array(command["target"]["position_mm"])
    held = np.array(interrupted["pose"]["position_mm"])
    assert 0.0 < np.linalg.norm(held - start) < 3.0 and interrupted["to_target_mm"] == pytest.approx(np.linalg.norm(target - held), abs=0.2)
    assert interrupted["to_target_mm"] > 2.5, "one slice (0.02 s at 2 mm/s) moves 0.04 mm: the stop took effect at once"
    fault = next(e for e in after if e["type"] == "fault" and e.get("subtask") == "probe")
    assert fault["status"] == "aborted" and "stopped by the operator (page-test)" in fault["reason"] and fault["seq"] > interrupted["seq"]
    safe = {e["arm"]: e for e in reversed(after) if e["type"] == "safe_stop"}  # each arm's first
    assert set(safe) == {"psm1", "psm2"}
    assert safe["psm1"]["reason"].startswith("stopped by the operator") and not safe["psm1"].get("already_safe")
    retreat = [e for e in after if e["type"] == "command" and e.get("arm") == "psm1" and e["seq"] > safe["psm1"]["seq"]]
    assert retreat and retreat[-1]["step"] == "retreat", "the safe stop's moves are not interrupted by the stop that caused it"
    measured = [e for e in after if e["type"] == "measured" and e.get("arm") == "psm1" and e["seq"] > retreat[-1]["seq"]]
    assert measured and measured[0]["error_mm"] < 0.5
    end = next(e for e in evs if e["type"] == "subtask_end" and e["subtask"] == "probe")
    assert end["status"] == "aborted" and "stopped by the operator" in end["reason"]


def test_stop_during_a_jaw_move_holds_the_jaw_part_way(tmp_path):
    result, evs = _run_stopped_in("open_jaw", tmp_path)  # the retraction opens its jaws before the grasp
    command = next(e for e in evs if e["type"] == "command" and e.get("step") == "open_jaw")
    interrupted = next(e for e in evs if e["type"] == "motion_interrupted")
    assert interrupted["seq"] > command["seq"] and interrupted["arm"] == command["arm"] and interrupted["step"] == "open_jaw"
    assert 0.0 < interrupted["jaw_deg"] < interrupted["target_jaw_deg"]
    assert result.status == "aborted"


def test_without_a_console_moves_are_waited_on_whole(tmp_path):
    """No operator: no interrupt is polled (the moves are not sliced) and the run succeeds."""
    path = tmp_path / "workflow.yaml"
    path.write_text(workflow(TWO_ARM))
    result = Engine(validate_file(path), tmp_path / "run", seed=1).run()
    assert result.status == "succeeded"
    assert not any(e["type"] == "motion_interrupted" for e in events(tmp_path / "run"))


def _arm(clock: SimClock) -> DryRunArm:
    arm = DryRunArm("psm1", clock, FaultBook([]), Pose.from_position(np.array([0.0, 0.0, -0.05])), 0.0, np.random.default_rng(0), 0.001)
    arm.enable(1.0)
    arm.home(1.0)
    return arm


def test_an_interrupted_dry_run_move_holds_where_it_got():
    clock = SimClock()
    arm = _arm(clock)
    calls = []

    class Stop(Exception):
        pass

    def check() -> None:
        calls.append(clock.now())
        if len(calls) == 10:
            raise Stop

    goal = Pose.from_position(np.array([0.0, 0.0, -0.15]))  # 100 mm at 10 mm/s: 10 s
    t0 = clock.now()
    with pytest.raises(Stop):
        arm.move_cp(goal, 0.01).wait_interruptible(30.0, check)
    assert clock.now() - t0 == pytest.approx(0.2, abs=1e-9), "ten slices of 0.02 s"
    moved_mm = np.linalg.norm(arm.actual_pose.position - np.array([0.0, 0.0, -0.05])) * 1000
    assert moved_mm == pytest.approx(10 * 0.02 / 10.001 * 100, rel=1e-3)
    assert arm.setpoint_cp().distance_to(arm.actual_pose) == 0.0, "the arm holds where the move brought it"
    arm.move_cp(goal, 0.01).wait_interruptible(30.0, lambda: None)  # an uninterrupted one completes
    assert arm.actual_pose.distance_to(goal) == 0.0


def test_the_paced_clock_runs_at_its_factor_against_the_wall():
    clock = SimClock(real_time_factor=10.0)
    t0 = time.monotonic()
    for _ in range(20):
        clock.sleep(0.05)  # 1 s of simulated time in slices
    wall = time.monotonic() - t0
    assert clock.now() == pytest.approx(1.0)
    assert 0.09 <= wall < 0.6, f"1 s at 10x should take 0.1 s of wall time, took {wall:.3f} s"
    fast = SimClock()
    t0 = time.monotonic()
    fast.sleep(1000.0)
    assert time.monotonic() - t0 < 0.05 and fast.now() == 1000.0
    with pytest.raises(ValueError, match="negative"):
        SimClock(-1.0)


def test_real_time_factor_paces_a_run(tmp_path):
    """The whole run's simulated time lasts at least simulated / factor of wall time."""
    setup = SETUP + "  backends:\n    dry-run:\n      real_time_factor: 50\n"
    path = tmp_path / "workflow.yaml"
    path.write_text(workflow(TWO_ARM, setup))
    t0 = time.monotonic()
    result = Engine(validate_file(path), tmp_path / "run", seed=1).run()
    wall = time.monotonic() - t0
    end = events(tmp_path / "run")[-1]
    assert result.status == "succeeded"
    assert wall >= end["t_sim_s"] / 50 * 0.95, f"{end['t_sim_s']:.1f} s simulated in {wall:.2f} s of wall time at 50x"


def test_real_time_factor_is_validated_with_its_location(tmp_path):
    from conftest import run_spm

    setup = SETUP + "  backends:\n    dry-run:\n      real_time_factor: -2\n"
    path = tmp_path / "workflow.yaml"
    path.write_text(workflow(TWO_ARM, setup))
    res = run_spm("validate", path)
    assert res.code == 2 and "real_time_factor" in res.err and "Traceback" not in res.err
