"""The ROS 2 implementation of :class:`spm_builtins.backends.dvrk.link.Transport` (rclpy).

The same CRTK topics as :mod:`spm_builtins.backends.dvrk.ros1.transport`, with the QoS of the dVRK's
ROS 2 stack: reliable everywhere; ``operating_state``, ``error``, ``warning``, ``status`` and
``state_command`` transient-local (ROS 1 latches all but ``state_command``: a late subscriber still
gets the last one; ``state_command`` is transient-local as the dVRK's ROS 2 topics were specified for this backend,
issue 19, not yet checked against a console;
``operating_state`` keeps its last :data:`OP_STATE_DEPTH`);
the 100 Hz state (``measured_cp``, ``setpoint_cp``, ``jaw/measured_js``) keeps the last message only.

The node lives in an :class:`rclpy.context.Context` of its own (a process may hold other rclpy nodes),
spun by one executor thread. ROS 2 has no parameter server and no global ``/use_sim_time``: the
simulator (``spm dvrk-sim --ros 2``) publishes its parameters as JSON on the transient-local topic
:data:`PARAMETERS_TOPIC` (``{"/use_sim_time": true, "/dvrk_sim": {...}}``), which :meth:`Ros2Transport.param`
reads; when it says ``/use_sim_time``, the node's own ``use_sim_time`` is set before the backend
reads the clock (``/clock``). A killed simulator takes its transient-local parameters with it.
"""

from __future__ import annotations

import json
import threading
import time

from spm_builtins.backends.dvrk.crtk_link import CrtkArmLink
from spm_builtins.backends.dvrk.feed import ArmFeed, StereoFeed
from spm_builtins.backends.dvrk.ros2 import convert
from spm_builtins.backends.dvrk.ros2.env import activate

PARAMETERS_TOPIC = "/spm_parameters"
"""std_msgs/String (JSON object of absolute parameter names), transient-local."""
DISCOVERY_S = 5.0
"""At most this long (wall s) the transport waits at start to learn whether a simulator is there."""
SETTLE_S = 1.0
"""It stops waiting this long after a publisher of an arm's ``measured_cp`` was discovered when
nothing of a simulator was (a real robot's console: its endpoints come together, so start takes
that much longer on a robot; other nodes, a test's peer or a camera driver, do not count)."""
SIMULATOR_NODE = "dvrk_sim"
"""``spm dvrk-sim``'s nodes are named ``dvrk_sim`` and ``dvrk_sim_cameras``: once one of them,
``/clock`` or a :data:`PARAMETERS_TOPIC` publisher is seen, the transport waits for the parameters."""
PARAMETERS_WAIT_S = 5.0
"""How long (wall s) it then waits for that publisher's sample."""


OP_STATE_DEPTH = 10
"""The writer's history of ``operating_state`` (transient-local): a busy state followed within a
tick by the not-busy one must both arrive (with depth 1 on either side, one replaced the busy
state before it was taken on a loaded machine, and the busy protocol missed its acknowledgement:
measured in this project's tests). Joining late, a subscriber is sent up to this many past
states, oldest first: :meth:`Ros2Transport.arm` lets that replay pass before the backend reads
(an ENABLED from before a reset must not pass for the arm's state)."""
REPLAY_QUIET_S = 0.15
"""The replay is over when no ``operating_state`` came for this long (wall s)."""


def op_state_qos():
    """``operating_state``'s QoS: transient-local, reliable, keep-last :data:`OP_STATE_DEPTH`."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=OP_STATE_DEPTH, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


def qos_profiles():
    """(latched, state, command) QoS profiles: transient-local depth 1; keep-last 1; keep-last 10."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = dict(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, **reliable)
    state = QoSProfile(depth=1, durability=DurabilityPolicy.VOLATILE, **reliable)
    command = QoSProfile(depth=10, durability=DurabilityPolicy.VOLATILE, **reliable)
    return latched, state, command


class Ros2ArmLink(CrtkArmLink):
    convert = convert

    def __init__(self, node, namespace: str, cp_message: str, jaw: bool):
        from crtk_msgs.msg import OperatingState, StringStamped
        from geometry_msgs.msg import PoseStamped, TransformStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Empty, String

        self.node = node
        self.ns = namespace
        self.feed = ArmFeed()
        self._cp_type = PoseStamped if cp_message == "pose" else TransformStamped
        self._JointState, self._Empty, self._StringStamped = JointState, Empty, StringStamped
        latched, state, command = qos_profiles()
        t, sub = self._topic, node.create_subscription
        self._subs = [
            sub(self._cp_type, t("measured_cp"), self._on_measured_cp, state),
            sub(self._cp_type, t("setpoint_cp"), self._on_setpoint_cp, state),
            sub(OperatingState, t("operating_state"), self._on_op_state, op_state_qos()),
            sub(Bool, t("goal_reached"), self._on_goal_reached, command),
        ]
        for kind in ("error", "warning", "status"):
            self._subs.append(sub(String, t(kind), lambda msg, k=kind: self._on_text(msg, k), latched))
        pub = node.create_publisher
        self._pubs = {
            "move_cp": pub(self._cp_type, t("move_cp"), command),
            "servo_cp": pub(self._cp_type, t("servo_cp"), command),
            "hold": pub(Empty, t("hold"), command),
            "state_command": pub(StringStamped, t("state_command"), latched),
        }
        if jaw:
            self._subs.append(sub(JointState, t("jaw/measured_js"), self._on_jaw_js, state))
            self._pubs["jaw/move_jp"] = pub(JointState, t("jaw/move_jp"), command)
            self._pubs["jaw/servo_jp"] = pub(JointState, t("jaw/servo_jp"), command)

    # -- what rclpy says (the rest is CrtkArmLink's) -------------------------------------------
    def _now_s(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _stamp_now(self):
        return self.node.get_clock().now().to_msg()

    def _subscribers(self, publisher) -> int:
        return publisher.get_subscription_count()

    def drain(self, timeout_s: float = 0.25) -> None:
        """Wait (wall, at most ``timeout_s`` in all) until the subscribers acknowledged what was
        published (the last ``hold``): destroying a writer drops what is not acknowledged."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        for p in self._pubs.values():
            left = max(0.0, deadline - time.monotonic())
            try:
                p.wait_for_all_acked(Duration(seconds=left))
            except Exception:  # noqa: BLE001 - the context may be shutting down already
                return

    def close(self) -> None:
        self.drain()
        for s in self._subs:
            self.node.destroy_subscription(s)
        for p in self._pubs.values():
            self.node.destroy_publisher(p)
        self._subs, self._pubs = [], {}


class Ros2StereoLink:
    def __init__(self, node, topics: dict[str, str], tolerance_s: float, with_info: bool):
        from sensor_msgs.msg import CameraInfo, Image

        latched, state, _command = qos_profiles()
        from rclpy.qos import QoSProfile

        images = QoSProfile(depth=2, reliability=state.reliability, durability=state.durability)
        self.node = node
        self.feed = StereoFeed(tolerance_s)
        self.topics = topics
        self._subs = [node.create_subscription(Image, topics[side], lambda m, s=side: self._on_image(m, s), images) for side in ("left", "right")]
        if with_info:
            self._subs += [node.create_subscription(CameraInfo, topics[f"{side}_info"], lambda m, s=side: self._on_info(m, s), latched) for side in ("left", "right")]

    def _on_image(self, msg, side: str) -> None:
        try:
            pixels = convert.image_to_bgr(msg)
        except ValueError as exc:
            self.feed.put_error(f"{self.topics[side]}: {exc}")
            return
        self.feed.put_image(side, pixels, convert.stamp_s(msg.header))

    def _on_info(self, msg, side: str) -> None:
        self.feed.put_info(side, convert.info_to_dict(msg))

    def close(self) -> None:
        for s in self._subs:
            self.node.destroy_subscription(s)
        self._subs = []


class Ros2Transport:
    """An rclpy node in a context of its own, spun by one executor thread."""

    def __init__(self, node_name: str = "spm", discovery_s: float = DISCOVERY_S):
        activate()
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_msgs.msg import String

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(f"{node_name}_{id(self) & 0xFFFFFF:x}", context=self.context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._params: dict | None = None
        self._params_event = threading.Event()
        latched, _state_qos, _command = qos_profiles()
        self._param_sub = self.node.create_subscription(String, PARAMETERS_TOPIC, self._on_parameters, latched)
        self._stopping = threading.Event()
        self._spin = threading.Thread(target=self._spin_loop, name="spm-ros2-executor", daemon=True)
        self._spin.start()
        self._links: list = []
        self._discover_parameters(discovery_s)

    def _spin_loop(self) -> None:
        while not self._stopping.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_parameters(self, msg) -> None:
        try:
            doc = json.loads(msg.data)
        except ValueError:
            return
        if isinstance(doc, dict):
            self._params = doc
            self._params_event.set()

    def _discover_parameters(self, discovery_s: float) -> None:
        """Wait for a parameters publisher (``discovery_s``), then for its sample; set the node's
        ``use_sim_time`` when the parameters ask for it."""
        deadline, first_seen = time.monotonic() + discovery_s, None
        while not self._params_event.is_set() and not self._simulator_seen():
            now = time.monotonic()
            if first_seen is None and self._arm_publisher_seen():
                first_seen = now
            if now > deadline or (first_seen is not None and now - first_seen > SETTLE_S):
                return
            time.sleep(0.01)
        self._params_event.wait(PARAMETERS_WAIT_S)
        if self.param("/use_sim_time", False) is True:
            from rclpy.parameter import Parameter

            self.node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])

    def _arm_publisher_seen(self) -> bool:
        """Some node publishes a ``.../measured_cp`` (a dVRK console, or the simulator)."""
        names = [name for name, _types in self.node.get_topic_names_and_types() if name.endswith("/measured_cp")]
        return any(self.node.count_publishers(name) for name in names)

    def _simulator_seen(self) -> bool:
        """Something of ``spm dvrk-sim`` is in the graph (its nodes, ``/clock``, the parameters)."""
        if self.node.count_publishers(PARAMETERS_TOPIC) or self.node.count_publishers("/clock"):
            return True
        return any(name.startswith(SIMULATOR_NODE) for name, _ns in self.node.get_node_names_and_namespaces())

    def arm(self, namespace: str, cp_message: str, jaw: bool, replay_wait_s: float = 2.0) -> Ros2ArmLink:
        """The arm's link, once the transient-local replay of its past states is over (bounded:
        ``replay_wait_s`` for the first state, as long again for the replay; the backend reports an
        arm that stays silent)."""
        link = Ros2ArmLink(self.node, namespace, cp_message, jaw)
        self._links.append(link)
        feed = link.feed
        if feed.wait(lambda: feed.op_state is not None, replay_wait_s) is not None:
            deadline = time.monotonic() + replay_wait_s
            while time.monotonic() < deadline:
                seq = feed.seq()
                time.sleep(REPLAY_QUIET_S)
                if not feed.since(seq, "operating_state"):
                    break
        return link

    def stereo(self, topics: dict[str, str], tolerance_s: float, with_info: bool) -> Ros2StereoLink:
        link = Ros2StereoLink(self.node, topics, tolerance_s, with_info)
        self._links.append(link)
        return link

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def sleep(self, duration_s: float) -> None:
        """Sleep ``duration_s`` of ROS time (simulated when ``use_sim_time``; bounded polling)."""
        if duration_s <= 0:
            return
        if not self.uses_sim_time():
            time.sleep(duration_s)
            return
        end = self.now() + duration_s
        wall_limit = time.monotonic() + 60.0 + 10.0 * duration_s  # a stopped /clock must not hang
        while self.now() < end and time.monotonic() < wall_limit:
            time.sleep(0.002)

    def uses_sim_time(self) -> bool:
        return bool(self.node.get_parameter("use_sim_time").value)

    def param(self, name: str, default=None):
        """A parameter published on :data:`PARAMETERS_TOPIC` (``default`` when none is)."""
        params = self._params or {}
        return params.get(name, default)

    def node_alive(self, name: str, timeout_s: float = 1.0) -> bool:
        """A node named ``name`` (``/dvrk_sim``) is in the ROS 2 graph (discovery drops a dead one)."""
        want = name.rstrip("/")
        deadline = time.monotonic() + timeout_s
        while True:
            names = {f"{ns.rstrip('/')}/{n}" for n, ns in self.node.get_node_names_and_namespaces()}
            if want in names:
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)

    def close(self) -> None:
        for link in self._links:
            link.close()
        self._links = []
        self._stopping.set()
        self._spin.join(2.0)
        if self.context.ok():
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            self.rclpy.shutdown(context=self.context)
