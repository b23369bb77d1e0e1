"""The dVRK backend in this process against a real ROS master and ``spm dvrk-sim`` over loopback:
start-up checks, enable and home, moves and jaw moves by the busy protocol, a refused goal, the
watchdog, FAULT mid-move, a lost command, and the fault latch. No mock of ROS anywhere."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from dvrk_support import Master, Sim, require_ros
from spm.backend import ArmFault, BackendError, MoveTimeout, State
from spm.geometry import Pose, rotation_aligning_z
from spm.models import SetupSpec

RATE = 5.0
"""Simulated seconds per wall second of the module's simulator."""


@pytest.fixture(scope="module")
def ros(tmp_path_factory):
    require_ros()
    logs = tmp_path_factory.mktemp("ros")
    master = Master(logs)
    previous = {k: os.environ.get(k) for k in master.env()}
    os.environ.update(master.env())  # this process's node (one per process) talks to this master
    sim = Sim(master, "--arms", "PSM1,PSM2", "--rate", str(RATE), "--disabled", "--nice", "0", log_dir=logs)
    from backends.dvrk.ros1.node import ensure_node

    ensure_node("spm_test")
    import rospy
    from std_msgs.msg import String

    inject = rospy.Publisher("/dvrk_sim/inject", String, queue_size=10)
    deadline = time.monotonic() + 10
    while inject.get_num_connections() == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    yield master, sim, inject
    inject.unregister()
    assert sim.stop() == 0, sim.log()
    master.stop()
    for k, v in previous.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def _inject(ros, text: str) -> None:
    ros[2].publish(text)


def backend(ros, *, home: bool = True, watchdog_s: float = 0.2, **extra):
    """A started backend for psm1 and psm2 (the arms reset to DISABLED first).

    The watchdog is 0.2 s here, not the default 50 ms: this machine is shared with other jobs, and
    only the watchdog test itself needs the tight limit (its pose stops coming altogether)."""
    from backends.dvrk.backend import DvrkBackend
    from backends.dvrk.options import DvrkOptions

    for arm in ("PSM1", "PSM2"):
        _inject(ros, f"{arm} reset")
    time.sleep(0.1)
    setup = SetupSpec.model_validate({"arms": {"psm1": {}, "psm2": {}}})
    b = DvrkBackend(setup, DvrkOptions(home=home, watchdog_max_age_s=watchdog_s, **extra))
    b.start()
    return b


@pytest.fixture
def homed(ros):
    b = backend(ros)
    b._test_ros = ros
    for arm in b.arms.values():
        arm.enable(10.0)
        arm.home(10.0)
    yield b
    b.stop()


def _busy_sequence(arm, seq0: int) -> list[bool]:
    return [item.value.is_busy for kind, item in arm.feed.since(seq0, "operating_state")]


def test_refuses_to_start_unless_enabled_and_homed(ros):
    with pytest.raises(ArmFault, match=r"psm1 \(/PSM1\) is DISABLED and not homed: enable and home it from the dVRK console"):
        b = backend(ros, home=False)
        b.stop()


def test_refuses_to_start_when_a_namespace_is_silent(ros):
    from backends.dvrk.backend import DvrkBackend
    from backends.dvrk.options import DvrkOptions

    setup = SetupSpec.model_validate({"arms": {"psm3": {}}})
    b = DvrkBackend(setup, DvrkOptions(connect_timeout_s=0.5))
    with pytest.raises(BackendError, match=r"arm psm3: nothing received on /PSM3/measured_cp, /PSM3/operating_state"):
        b.start()
    b.stop()


def test_enable_and_home(ros):
    b = backend(ros)
    arm = b.arms["psm1"]
    try:
        assert arm.operating_state().state == State.DISABLED and not arm.operating_state().is_homed
        with pytest.raises(ArmFault, match="DISABLED"):
            arm.move_cp(arm.measured_cp().pose, 0.01)
        seq0 = arm.feed.seq()
        arm.enable(10.0)
        assert arm.operating_state().state == State.ENABLED
        arm.home(10.0)
        op = arm.operating_state()
        assert op.state == State.ENABLED and op.is_homed and not op.is_busy
        assert _busy_sequence(arm, seq0)[-2:] == [True, False]
        assert np.allclose(arm.measured_cp().pose.position, [0.0, 0.0, -0.04], atol=1e-6)
        assert "simulated-time" in b.capabilities and "simulator-truth" in b.capabilities
    finally:
        b.stop()


def test_move_cp_and_jaw_complete_by_the_busy_protocol_at_the_commanded_speed(homed):
    arm = homed.arms["psm1"]
    start = arm.measured_cp().pose
    goal = Pose.from_position(start.position + np.array([0.01, 0.0, -0.01]))
    seq0 = arm.feed.seq()
    t0 = homed.clock.now()
    arm.move_cp(goal, 0.01).wait(10.0)  # 14.1 mm at 10 mm/s (the simulator's own move_cp runs at 50)
    elapsed = homed.clock.now() - t0
    assert 1.35 < elapsed < 1.41 + 1.0, elapsed
    assert arm.measured_cp().pose.distance_to(goal) < 1e-6
    assert _busy_sequence(arm, seq0) == [True, False]
    busy = arm.feed.since(seq0, "operating_state")[0][1]
    assert busy.stamp_s >= homed.clock.absolute(t0)
    # goal_reached comes on its own topic: it may arrive just after the not-busy state
    reached = arm.feed.wait(lambda: [item.value for _k, item in arm.feed.since(seq0, "goal_reached")], 1.0)
    assert reached == [True]
    seq1 = arm.feed.seq()
    arm.jaw.move_jp(np.radians(40), np.radians(80)).wait(5.0)
    assert abs(arm.jaw.measured_js().position[0] - np.radians(40)) < 1e-6
    assert _busy_sequence(arm, seq1) == [True, False]
    assert homed.arms["psm2"].measured_cp().pose.distance_to(Pose.from_position([0.0, 0.0, -0.04])) < 1e-6


def test_a_refused_goal_is_a_fault_and_latches(homed):
    arm = homed.arms["psm1"]
    here = arm.measured_cp().pose
    unreachable = Pose(here.position + np.array([0.0, 0.0, -0.001]), rotation_aligning_z(np.array([1.0, 0.0, 0.3])))
    with pytest.raises(ArmFault, match=r"refused the move_cp goal \(goal_reached false.*inverse kinematics"):
        arm.move_cp(unreachable, 0.01).wait(5.0)
    assert arm.measured_cp().pose.distance_to(here) < 0.0015  # stayed where the refused setpoints began
    with pytest.raises(ArmFault, match="only the safe stop"):
        arm.move_cp(here, 0.01)
    arm.hold()  # the safe stop starts with hold: its moves are let through
    arm.move_cp(here, 0.01).wait(5.0)
    homed.arms["psm2"].move_cp(Pose.from_position([0.0, 0.0, -0.045]), 0.01).wait(5.0)  # the other arm is unaffected


def test_the_watchdog_catches_a_stale_measured_cp(ros):
    b = backend(ros, watchdog_s=0.05)  # the default
    try:
        arm = b.arms["psm2"]
        arm.enable(10.0)
        arm.home(10.0)
        arm.measured_cp()
        _inject(ros, "PSM2 stale")
        deadline = time.monotonic() + 2.0
        with pytest.raises(ArmFault, match=r"psm2: watchdog: /PSM2/measured_cp is \d+ ms old \(limit 50 ms\)"):
            while time.monotonic() < deadline:
                arm.measured_cp()
                time.sleep(0.005)
        _inject(ros, "PSM2 fresh")
        with pytest.raises(ArmFault, match="only the safe stop"):
            arm.move_cp(Pose.from_position([0.0, 0.0, -0.05]), 0.01)
    finally:
        _inject(ros, "PSM2 fresh")
        b.stop()


def test_a_stale_pose_mid_move_stops_the_move(homed):
    arm = homed.arms["psm1"]
    motion = arm.move_cp(Pose.from_position([0.0, 0.0, -0.08]), 0.01)  # 4 s of motion
    time.sleep(0.1)
    _inject(homed_ros(homed), "PSM1 stale")
    try:
        with pytest.raises(ArmFault, match="watchdog"):
            motion.wait(10.0)
    finally:
        _inject(homed_ros(homed), "PSM1 fresh")


def homed_ros(b):
    return b._test_ros


def test_fault_mid_move(homed):
    arm = homed.arms["psm1"]
    start = arm.measured_cp().pose
    goal = Pose.from_position([0.0, 0.0, -0.08])
    motion = arm.move_cp(goal, 0.01)  # 40 mm at 10 mm/s: 4 s simulated, 0.8 s wall
    time.sleep(0.3)
    _inject(homed_ros(homed), "PSM1 fault")
    with pytest.raises(ArmFault, match="went to FAULT during the move_cp|reported an error during the move_cp: PSM1: simulated fault"):
        motion.wait(10.0)
    time.sleep(0.1)
    stopped = arm.measured_cp().pose
    assert 0.005 < stopped.distance_to(start) < 0.035  # stopped part-way
    assert arm.operating_state().state == State.FAULT
    arm.hold()
    with pytest.raises(ArmFault, match="FAULT"):
        arm.move_cp(start, 0.01)  # not even the safe stop moves an arm in FAULT
    time.sleep(0.2)
    assert arm.measured_cp().pose.distance_to(stopped) < 1e-9


def test_a_lost_command_times_out(homed):
    arm = homed.arms["psm1"]
    _inject(homed_ros(homed), "PSM1 drop")
    time.sleep(0.1)
    with pytest.raises(MoveTimeout, match="no busy state within 0.5 s of the move_cp command"):
        arm.move_cp(Pose.from_position([0.0, 0.0, -0.045]), 0.01).wait(10.0)


def test_move_timeout_in_ros_time(homed):
    arm = homed.arms["psm1"]
    with pytest.raises(MoveTimeout, match="did not complete within 0.50 s"):
        arm.move_cp(Pose.from_position([0.0, 0.0, -0.06]), 0.01).wait(0.5)
    with pytest.raises(ArmFault, match="only the safe stop"):
        arm.jaw.move_jp(0.2, 1.0)
