"""The ROS 2 halves of tests/test_dvrk_ros2.py, run in a child Python of their own
(``python tests/dvrk_ros2_cases.py CASE``; prints one JSON line ``RESULT {...}``).

A child, because one process uses one ROS: the pytest process may have imported ROS 1's
``std_msgs`` (tests/test_dvrk_backend.py), which ROS 2's would have to replace. Each case talks
to the ``spm dvrk-sim --ros 2`` that the test started (arms PSM1, PSM2, DISABLED at start) with a
plain rclpy peer node of its own (not the project's transport) and, where named, the backend.
What is measured is returned; the test asserts on it.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from spm_builtins.backends.dvrk.ros2.env import activate

activate()
import rclpy  # noqa: E402 - after activate() puts the ROS 2 wheels on the path
from rclpy.node import Node  # noqa: E402 - as above
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402 - as above


class Peer:
    """A plain rclpy node (default context), spun by hand."""

    def __init__(self):
        rclpy.init()
        self.node = Node("test_peer")
        from std_msgs.msg import String

        self.inject_pub = self.node.create_publisher(String, "/dvrk_sim/inject", 10)
        self.String = String
        self.subs: dict = {}
        self.wait(lambda: self.node.count_subscribers("/dvrk_sim/inject") > 0, 10.0)

    def spin(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.01)

    def wait(self, predicate, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate():
                return True
            rclpy.spin_once(self.node, timeout_sec=0.01)
        return bool(predicate())

    def inject(self, text: str) -> None:
        self.inject_pub.publish(self.String(data=text))
        self.spin(0.05)

    def heard(self, cls, topic: str, qos) -> list:
        """A list that the messages on ``topic`` are appended to (while this peer spins); its
        subscription is in :attr:`subs` under ``topic``."""
        got: list = []
        self.subs[topic] = self.node.create_subscription(cls, topic, got.append, qos)
        return got


def latched_qos(durability=DurabilityPolicy.TRANSIENT_LOCAL):
    return QoSProfile(depth=1, durability=durability, reliability=ReliabilityPolicy.RELIABLE)


def backend(peer: Peer, *, home: bool = True, watchdog_s: float = 0.2):
    """A started backend for psm1 and psm2 (reset to DISABLED first; ``home``: enabled and homed
    here). ``home: true`` in the options lets it start with DISABLED arms, as in the ROS 1 tests."""
    from spm.model.workflow import SetupSpec
    from spm_builtins.backends.dvrk.backend import DvrkBackend
    from spm_builtins.backends.dvrk.options import DvrkOptions

    for arm in ("PSM1", "PSM2"):
        peer.inject(f"{arm} reset")
    peer.spin(0.1)
    b = DvrkBackend(SetupSpec.model_validate({"arms": {"psm1": {}, "psm2": {}}}), DvrkOptions(ros=2, home=True, watchdog_max_age_s=watchdog_s))
    try:
        b.start()
        if home:
            for arm in b.arms.values():
                arm.enable(10.0)
                arm.home(10.0)
    except BaseException:
        b.stop()
        raise
    return b


def busy(arm, seq0: int) -> list[bool]:
    return [item.value.is_busy for _kind, item in arm.feed.since(seq0, "operating_state")]


# -- cases --------------------------------------------------------------------------------------
def case_types(peer: Peer) -> dict:
    """The graph's type names, the fields a peer reads, and the latched state for a late subscriber."""
    from crtk_msgs.msg import OperatingState
    from geometry_msgs.msg import PoseStamped

    peer.spin(0.5)  # the simulator has published its state long before this subscriber exists
    types = {name: kinds for name, kinds in peer.node.get_topic_names_and_types() if name.startswith(("/PSM1/", "/clock", "/spm_parameters"))}
    from spm_builtins.backends.dvrk.ros2.transport import op_state_qos

    late = peer.heard(OperatingState, "/PSM1/operating_state", op_state_qos())
    volatile = peer.heard(OperatingState, "/PSM1/operating_state", latched_qos(DurabilityPolicy.VOLATILE))
    poses = peer.heard(PoseStamped, "/PSM1/measured_cp", QoSProfile(depth=1))
    peer.wait(lambda: late and poses, 5.0)
    peer.spin(0.3)
    op, pose = late[-1], poses[-1]
    return {
        "types": types,
        "late_latched": len(late),
        "late_states": [m.state for m in late],
        "late_volatile": len(volatile),
        "state": [op.state, bool(op.is_homed), bool(op.is_busy)],
        "pose_m": [pose.pose.position.x, pose.pose.position.y, pose.pose.position.z],
        "pose_stamp_s": pose.header.stamp.sec + pose.header.stamp.nanosec * 1e-9,
    }


def case_busy_protocol(peer: Peer) -> dict:
    """Enable, home, a move and a jaw move by the busy protocol; the peer hears move_cp and the
    (transient-local) state_command the backend sent."""
    from crtk_msgs.msg import StringStamped
    from geometry_msgs.msg import PoseStamped

    from spm.geometry import Pose

    b = backend(peer, home=False)
    commands = peer.heard(StringStamped, "/PSM1/state_command", latched_qos())
    moves = peer.heard(PoseStamped, "/PSM1/move_cp", QoSProfile(depth=10))
    try:
        # the backend's command writers are volatile: the peer hears what is sent once they matched it
        subs = [peer.subs["/PSM1/state_command"], peer.subs["/PSM1/move_cp"]]
        assert peer.wait(lambda: all(sub.get_publisher_count() > 0 for sub in subs), 10.0), "the peer's subscriptions did not match the backend's publishers"
        arm = b.arms["psm1"]
        first = arm.operating_state()
        seq_home = arm.feed.seq()
        arm.enable(10.0)
        arm.home(10.0)
        homed = busy(arm, seq_home)[-2:]
        start = arm.measured_cp().pose
        goal = Pose.from_position(start.position + np.array([0.01, 0.0, -0.01]))
        seq0 = arm.feed.seq()
        t0 = b.clock.now()
        arm.move_cp(goal, 0.01).wait(10.0)
        elapsed = b.clock.now() - t0
        move_busy = busy(arm, seq0)
        time.sleep(0.05)  # measured_cp and operating_state are two DDS writers: the pose of the tick that ended the move may come after its state
        error_m = arm.measured_cp().pose.distance_to(goal)
        seq1 = arm.feed.seq()
        arm.jaw.move_jp(np.radians(40), np.radians(80)).wait(5.0)
        time.sleep(0.05)
        jaw_rad = arm.jaw.measured_js().position[0]
        jaw_busy = busy(arm, seq1)
        peer.wait(lambda: moves and len(commands) >= 1, 3.0)
        return {
            "first": [first.state.value, first.is_homed], "homed_busy": homed, "elapsed_s": elapsed, "move_busy": move_busy,
            "error_m": error_m, "jaw_rad": jaw_rad, "jaw_busy": jaw_busy, "capabilities": sorted(c.value for c in b.capabilities),
            "peer_move_cp": [[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in moves][-1:],
            "peer_state_command": [c.string for c in commands], "goal_m": [float(v) for v in goal.position],
        }
    finally:
        b.stop()


def case_watchdog(peer: Peer) -> dict:
    """``stale`` stops PSM2's state: the 50 ms watchdog faults the arm; after it only the safe stop."""
    from spm.backend import ArmFault
    from spm.geometry import Pose

    b = backend(peer, watchdog_s=0.05)
    try:
        arm = b.arms["psm2"]
        arm.measured_cp()
        peer.inject("PSM2 stale")
        message, deadline = None, time.monotonic() + 2.0
        while time.monotonic() < deadline and message is None:
            try:
                arm.measured_cp()
            except ArmFault as exc:
                message = str(exc)
            time.sleep(0.005)
        peer.inject("PSM2 fresh")
        try:
            arm.move_cp(Pose.from_position([0.0, 0.0, -0.05]), 0.01)
            after = "moved"
        except ArmFault as exc:
            after = str(exc)
        return {"watchdog": message, "after": after}
    finally:
        peer.inject("PSM2 fresh")
        b.stop()


def case_fault_mid_move(peer: Peer) -> dict:
    """FAULT injected once the arm has moved 10 mm of a 40 mm move: the move ends as a fault part-way."""
    from spm.backend import ArmFault
    from spm.geometry import Pose

    b = backend(peer)
    try:
        arm = b.arms["psm1"]
        start = arm.measured_cp().pose
        motion = arm.move_cp(Pose.from_position([0.0, 0.0, -0.08]), 0.01)
        deadline = time.monotonic() + 10.0
        while arm.measured_cp().pose.distance_to(start) < 0.01 and time.monotonic() < deadline:
            time.sleep(0.002)
        at_inject_m = arm.measured_cp().pose.distance_to(start)
        peer.inject("PSM1 fault")
        try:
            motion.wait(10.0)
            fault = None
        except ArmFault as exc:
            fault = str(exc)
        time.sleep(0.1)
        stopped = arm.measured_cp().pose
        return {"fault": fault, "at_inject_m": at_inject_m, "moved_m": stopped.distance_to(start), "state": arm.operating_state().state.value}
    finally:
        b.stop()


CASES = {"types": case_types, "busy_protocol": case_busy_protocol, "watchdog": case_watchdog, "fault_mid_move": case_fault_mid_move}


def main(name: str) -> int:
    peer = Peer()
    try:
        result = CASES[name](peer)
    finally:
        peer.node.destroy_node()
        rclpy.shutdown()
    print("RESULT " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
