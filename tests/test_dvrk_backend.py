"""The dVRK backend in this process against a real ROS master and ``spm dvrk-sim`` over loopback:
start-up checks, enable and home, moves and jaw moves by the busy protocol (also with an
unstamped operating_state), a wrist turn streamed at the angular speed, a refused goal, the
watchdog (silence and a re-sent old pose), FAULT mid-move, a lost command, the fault latch, a
retractor's grasp ended by a fault, leftover simulator parameters, and what stopping does (hold,
priority). No mock of ROS anywhere: what the backend sends is heard by real rospy subscribers."""

from __future__ import annotations

import math
import os
import re
import threading
import time

import numpy as np
import pytest
from dvrk_support import Master, Sim, free_port, require_ros

from spm.backend import ArmFault, BackendError, Capability, MoveTimeout, State
from spm.geometry import Pose, rotation_aligning_z, rotation_rpy
from spm.model.workflow import SetupSpec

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
    from spm_builtins.backends.dvrk.ros1.node import ensure_node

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
    from spm_builtins.backends.dvrk.backend import DvrkBackend
    from spm_builtins.backends.dvrk.options import DvrkOptions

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


class Heard:
    """Real rospy subscribers (this process's node) recording, in arrival order, what is
    published on ``topics`` (name -> message class) as (topic, message, monotonic arrival)."""

    def __init__(self, topics: dict):
        import rospy

        self.lock = threading.Lock()
        self.messages: list[tuple[str, object, float]] = []
        self.subs = [rospy.Subscriber(t, cls, self._on, callback_args=t, tcp_nodelay=True) for t, cls in topics.items()]
        deadline = time.monotonic() + 5.0
        while any(sub.get_num_connections() == 0 for sub in self.subs):
            assert time.monotonic() < deadline, "the test's subscribers did not connect to the backend's publishers"
            time.sleep(0.01)

    def _on(self, msg, topic: str) -> None:
        with self.lock:
            self.messages.append((topic, msg, time.monotonic()))

    def of(self, topic: str) -> list:
        with self.lock:
            return [m for t, m, _w in self.messages if t == topic]

    def close(self, settle_s: float = 0.1) -> None:
        time.sleep(settle_s)  # what was sent last is still on its way
        for sub in self.subs:
            sub.unregister()


def _busy_sequence(arm, seq0: int) -> list[bool]:
    return [item.value.is_busy for kind, item in arm.feed.since(seq0, "operating_state")]


def test_refuses_to_start_unless_enabled_and_homed(ros):
    with pytest.raises(ArmFault, match=r"psm1 \(/PSM1\) is DISABLED and not homed: enable and home it from the dVRK console"):
        b = backend(ros, home=False)
        b.stop()


def test_refuses_to_start_when_a_namespace_is_silent(ros):
    from spm_builtins.backends.dvrk.backend import DvrkBackend
    from spm_builtins.backends.dvrk.options import DvrkOptions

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
        assert {Capability.SIMULATED_TIME, Capability.SIMULATOR_TRUTH} <= b.capabilities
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
    reached = arm.feed.wait(lambda: [item.value for _k, item in arm.feed.since(seq0, "goal_reached")], 5.0)  # bounded; 1 s was missed once in a fresh-clone CI run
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
    arm.hold()  # a Dwell step or a hand-over holds too: hold opens nothing
    with pytest.raises(ArmFault, match="only the safe stop"):
        arm.move_cp(here, 0.01)
    arm.begin_safe_stop()  # the guarded arm's safe stop: its moves are let through (the arm is ENABLED)
    try:
        arm.move_cp(here, 0.01).wait(5.0)
    finally:
        arm.end_safe_stop()
    with pytest.raises(ArmFault, match="only the safe stop"):
        arm.jaw.move_jp(0.1, 1.0)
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
    arm.begin_safe_stop()
    with pytest.raises(ArmFault, match="FAULT"):
        arm.move_cp(start, 0.01)  # not even the safe stop moves an arm in FAULT
    arm.end_safe_stop()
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


def test_a_wrist_turn_in_place_is_streamed_at_the_angular_speed(homed):
    from geometry_msgs.msg import PoseStamped

    from spm_builtins.backends.dvrk.ros1 import convert

    arm = homed.arms["psm1"]
    start = arm.measured_cp().pose
    turn = math.radians(75)
    goal = Pose(start.position.copy(), start.rotation @ rotation_rpy(0, 0, turn))  # a roll about the tool axis, same position
    heard = Heard({"/PSM1/servo_cp": PoseStamped})
    t0 = homed.clock.now()
    arm.move_cp(goal, 0.01, math.radians(30)).wait(10.0)  # 75 deg at 30 deg/s: 2.5 s (0.5 s wall at 5x)
    elapsed = homed.clock.now() - t0
    heard.close()
    assert 2.5 <= elapsed < 2.5 + 1.0, elapsed
    msgs = heard.of("/PSM1/servo_cp")
    poses = [convert.pose_from_msg(m) for m in msgs]
    angles = np.degrees([start.angle_to(p) for p in poses])
    assert len(poses) >= 20, len(poses)  # streamed, not one jump
    assert max(p.distance_to(start) for p in poses) < 1e-9
    assert np.all(np.diff(angles) >= -1e-6) and abs(angles[-1] - 75.0) < 1e-6 and np.max(np.diff(angles)) < 15.0
    assert msgs[-1].header.stamp.to_sec() - msgs[0].header.stamp.to_sec() > 2.2  # over about angle / angular speed
    assert arm.measured_cp().pose.angle_to(goal) < 1e-6


def test_a_fault_of_the_holding_arm_ends_its_grasp(homed):
    from spm.plan.motion import ArmLimits, JawMove
    from spm.run.guarded_arm import GuardedArm

    arm = homed.arms["psm2"]
    records = []
    guarded = GuardedArm(arm, ArmLimits("psm2", homed.setup.arms["psm2"]), lambda type_, **f: records.append((type_, f)), homed.clock)
    guarded.run_step(JawMove(guarded.limits.grasp_jaw, guarded.limits.max_jaw_speed, grasp=True, label="grasp"), "grasp")
    guarded.holding = "retract"
    assert guarded.sense_grasp() == "retract" and arm.jaw.holding_lost() is None
    _inject(homed_ros(homed), "PSM2 fault")
    deadline = time.monotonic() + 2.0
    while guarded.sense_grasp() is not None:
        assert time.monotonic() < deadline, "the retractor's fault was not noticed"
        time.sleep(0.01)
    lost = [f for t, f in records if t == "grasp_lost"]
    assert len(lost) == 1 and lost[0]["holding"] == "retract" and re.search(r"FAULT|simulated fault", lost[0]["reason"])
    assert guarded.lost == ("retract", lost[0]["reason"]) and arm.fault is not None  # latched: only the safe stop now
    # the watchdog's rule ends a grasp too: a stale pose
    psm1 = homed.arms["psm1"]
    assert psm1.jaw.holding_lost() is None
    _inject(homed_ros(homed), "PSM1 stale")
    try:
        deadline = time.monotonic() + 2.0
        while (reason := psm1.jaw.holding_lost()) is None:
            assert time.monotonic() < deadline, "a stale measured_cp did not end the grasp"
            time.sleep(0.01)
        assert "watchdog" in reason
    finally:
        _inject(homed_ros(homed), "PSM1 fresh")


def test_moves_complete_when_operating_state_is_unstamped(homed):
    # a console that leaves the header stamps at 0 (or a robot PC whose clock lags ours): the
    # busy state is matched to the command by arrival and by the arm's own earlier stamps
    arm = homed.arms["psm1"]
    _inject(homed_ros(homed), "PSM1 unstamped")
    assert arm.feed.wait(lambda: arm.feed.op_state.stamp_s == 0.0, 2.0)
    seq0 = arm.feed.seq()
    arm.move_cp(Pose.from_position([0.0, 0.0, -0.045]), 0.02).wait(5.0)
    arm.jaw.move_jp(0.3, 2.0).wait(5.0)
    states = arm.feed.since(seq0, "operating_state")
    assert [item.value.is_busy for _k, item in states] == [True, False, True, False]
    assert all(item.stamp_s == 0.0 for _k, item in states)


def test_the_watchdog_catches_an_old_pose_re_sent(homed):
    arm = homed.arms["psm2"]
    arm.measured_cp()
    _inject(homed_ros(homed), "PSM2 replay")  # keeps publishing, the same pose with the same stamp
    try:
        deadline = time.monotonic() + 2.0
        with pytest.raises(ArmFault, match=r"psm2: watchdog: /PSM2/measured_cp is \d+ ms old \(limit 200 ms\); \d+ later messages carried no newer stamp"):
            while time.monotonic() < deadline:
                arm.measured_cp()
                time.sleep(0.005)
        assert arm.feed.cp_repeats >= 5  # messages kept coming
    finally:
        _inject(homed_ros(homed), "PSM2 fresh")


def test_leftover_simulator_parameters_are_not_truth(ros):
    import rosgraph

    master = ros[0]
    truth = {"hand_eye": {"psm1": {"cameras": ["stereo"], "R": np.eye(3).tolist(), "t_mm": [0.0, 0.0, 0.0]}}, "scene_depth_mm": {"stereo": 100.0}}
    leftover = rosgraph.Master("/old_sim", master_uri=master.uri)
    leftover.setParam("/old_sim", truth)
    try:
        b = backend(ros, simulator_ns="/old_sim")
        try:
            assert b.transport.node_alive("/dvrk_sim") and not b.transport.node_alive("/old_sim")
            # a killed simulator stays registered with the master; its API no longer answers
            leftover.registerSubscriber("/old_sim/inject", "std_msgs/String", f"http://127.0.0.1:{free_port()}/")
            assert not b.transport.node_alive("/old_sim")
        finally:
            b.stop()
        b = backend(ros, simulator_ns="/old_sim")
        try:
            assert b.hand_eye("psm1", "stereo") is None and Capability.SIMULATOR_TRUTH not in b.capabilities
            assert b.scene_depth_mm("stereo") is None  # a SimulatorTruth that knows nothing
        finally:
            b.stop()
    finally:
        leftover.deleteParam("/old_sim")


def test_stopping_mid_move_holds_the_arm(homed):
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Empty

    arm = homed.arms["psm1"]
    heard = Heard({"/PSM1/servo_cp": PoseStamped, "/PSM1/hold": Empty})
    arm.move_cp(Pose.from_position([0.0, 0.0, -0.08]), 0.01)  # 4 s of motion, streaming
    time.sleep(0.2)
    homed.stop()
    heard.close(0.2)
    with heard.lock:
        kinds = [(t, w) for t, _m, w in heard.messages]
    holds = [w for t, w in kinds if t == "/PSM1/hold"]
    servos = [w for t, w in kinds if t == "/PSM1/servo_cp"]
    assert servos and holds, kinds[-5:]
    assert holds[-1] >= servos[-1] - 0.005  # held after the last setpoint (two topics: arrival order within a few ms)
    with pytest.raises(ArmFault, match="the backend stopped"):
        arm.move_cp(Pose.from_position([0.0, 0.0, -0.05]), 0.01)


def test_the_priority_is_restored_at_stop(ros):
    tid = threading.get_native_id()
    before = os.getpriority(os.PRIO_PROCESS, tid)
    value = before + 1 if before < 19 else before - 1  # raising the nice value needs no privilege
    b = backend(ros, nice=value)
    try:
        assert os.getpriority(os.PRIO_PROCESS, tid) == value
    finally:
        b.stop()
    assert os.getpriority(os.PRIO_PROCESS, tid) == before
    b.stop()  # twice is harmless
    assert os.getpriority(os.PRIO_PROCESS, tid) == before


def test_an_interrupted_wait_holds_the_arm_part_way_and_does_not_latch(homed):
    """The operator's stop during a move (the guarded arm's interrupt, through
    ``wait_interruptible``): the stream ends, the arm holds short of its goal and stays there, and
    it is not latched: the safe stop's moves that follow are accepted."""
    arm = homed.arms["psm1"]
    start = arm.measured_cp().pose
    goal = Pose.from_position(start.position + np.array([0.0, 0.0, -0.04]))  # 40 mm at 10 mm/s: 4 s of ROS time, 0.8 s of wall

    class Stop(Exception):
        pass

    t0 = time.monotonic()

    def check() -> None:
        if time.monotonic() - t0 > 0.3:
            raise Stop

    with pytest.raises(Stop):
        arm.move_cp(goal, 0.01).wait_interruptible(20.0, check)
    time.sleep(0.2)  # the hold reaches the simulator
    held = arm.measured_cp().pose
    assert held.distance_to(start) > 0.002 and held.distance_to(goal) > 0.01, (held.distance_to(start), held.distance_to(goal))
    time.sleep(0.3)
    assert arm.measured_cp().pose.distance_to(held) < 1e-4, "the arm moved on after the stop"
    arm.move_cp(start, 0.02).wait(10.0)
    assert arm.measured_cp().pose.distance_to(start) < 1e-6
