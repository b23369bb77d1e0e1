"""The ROS 1 implementation of :class:`spm_builtins.backends.dvrk.link.Transport` (rospy).

Per arm namespace it subscribes to ``measured_cp``, ``setpoint_cp``, ``jaw/measured_js``,
``operating_state``, ``goal_reached``, ``error``, ``warning`` and ``status``, and advertises
``move_cp``, ``servo_cp``, ``jaw/move_jp``, ``jaw/servo_jp``, ``hold`` and ``state_command``.
Subscriptions ask for TCP_NODELAY (small state messages at 100 Hz). The arm's ``measured_js`` is
not subscribed: nothing reads the joints, and rospy gives every subscription a receive thread of
its own, each 100 Hz one more thread for ``measured_cp``'s to wait behind for the interpreter lock
(on a loaded machine the backend read ``measured_cp`` 40-100 ms late with the messages already in
its socket, issue 14).
"""

from __future__ import annotations

import time
import xmlrpc.client
from typing import Any

from spm_builtins.backends.dvrk.crtk_link import CrtkArmLink
from spm_builtins.backends.dvrk.feed import ArmFeed, StereoFeed
from spm_builtins.backends.dvrk.ros1 import convert
from spm_builtins.backends.dvrk.ros1.crtk_msgs import OperatingState, StringStamped
from spm_builtins.backends.dvrk.ros1.node import ensure_node, import_ros


class Ros1ArmLink(CrtkArmLink):
    convert = convert

    def __init__(self, rospy, namespace: str, cp_message: str, jaw: bool):
        from geometry_msgs.msg import PoseStamped, TransformStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Empty, String

        self.rospy = rospy
        self.ns = namespace
        self.feed = ArmFeed()
        self._cp_type = PoseStamped if cp_message == "pose" else TransformStamped
        self._JointState = JointState
        self._Empty = Empty
        self._StringStamped = StringStamped()
        t = self._topic
        sub = rospy.Subscriber
        self._subs = [
            sub(t("measured_cp"), self._cp_type, self._on_measured_cp, tcp_nodelay=True, queue_size=1),
            sub(t("setpoint_cp"), self._cp_type, self._on_setpoint_cp, tcp_nodelay=True, queue_size=1),
            sub(t("operating_state"), OperatingState(), self._on_op_state, tcp_nodelay=True),
            sub(t("goal_reached"), Bool, self._on_goal_reached, tcp_nodelay=True),
        ]
        for kind in ("error", "warning", "status"):
            self._subs.append(sub(t(kind), String, self._on_text, callback_args=kind, tcp_nodelay=True))
        pub = rospy.Publisher
        self._pubs = {
            "move_cp": pub(t("move_cp"), self._cp_type, queue_size=10, tcp_nodelay=True),
            "servo_cp": pub(t("servo_cp"), self._cp_type, queue_size=10, tcp_nodelay=True),
            "hold": pub(t("hold"), Empty, queue_size=10, tcp_nodelay=True),
            "state_command": pub(t("state_command"), self._StringStamped, queue_size=10, tcp_nodelay=True),
        }
        if jaw:
            self._subs.append(sub(t("jaw/measured_js"), JointState, self._on_jaw_js, tcp_nodelay=True, queue_size=1))
            self._pubs["jaw/move_jp"] = pub(t("jaw/move_jp"), JointState, queue_size=10, tcp_nodelay=True)
            self._pubs["jaw/servo_jp"] = pub(t("jaw/servo_jp"), JointState, queue_size=10, tcp_nodelay=True)

    # -- what rospy says (the rest is CrtkArmLink's) -------------------------------------------
    def _now_s(self) -> float:
        return self.rospy.get_time()

    def _stamp_now(self):
        return self.rospy.Time.now()

    def _subscribers(self, publisher) -> int:
        return publisher.get_num_connections()

    def drain(self, timeout_s: float = 0.25) -> None:
        """Wait (wall, at most ``timeout_s``) until the messages published so far (the last
        ``hold``) have left rospy's send queues: unregistering drops what is still queued."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            queued = [c for p in self._pubs.values() for c in getattr(p.impl, "connections", []) if getattr(c, "_queue", None)]
            if not queued:
                return
            time.sleep(0.002)

    def close(self) -> None:
        self.drain()
        for s in self._subs:
            s.unregister()
        for p in self._pubs.values():
            p.unregister()
        self._subs, self._pubs = [], {}


class _TimeoutTransport(xmlrpc.client.Transport):
    """XML-RPC over HTTP with a connect and read timeout (a dead node's port may not answer)."""

    def __init__(self, timeout_s: float):
        super().__init__()
        self.timeout_s = timeout_s

    def make_connection(self, host):
        conn = super().make_connection(host)
        conn.timeout = self.timeout_s
        return conn


class Ros1StereoLink:
    def __init__(self, rospy, topics: dict[str, str], tolerance_s: float, with_info: bool):
        from sensor_msgs.msg import CameraInfo, Image

        self.feed = StereoFeed(tolerance_s)
        self.topics = topics
        # a large receive buffer: one 640 x 480 BGR image is 0.9 MB
        self._subs = [rospy.Subscriber(topics[side], Image, self._on_image, callback_args=side, queue_size=2, buff_size=2**24, tcp_nodelay=True) for side in ("left", "right")]
        if with_info:
            self._subs += [rospy.Subscriber(topics[f"{side}_info"], CameraInfo, self._on_info, callback_args=side, queue_size=1) for side in ("left", "right")]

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
            s.unregister()
        self._subs = []


class Ros1Transport:
    """This process's rospy node, with the arms and cameras it was asked for."""

    def __init__(self, node_name: str = "spm"):
        self.rospy = import_ros()
        self.master = ensure_node(node_name)
        self._links: list = []

    def arm(self, namespace: str, cp_message: str, jaw: bool) -> Ros1ArmLink:
        link = Ros1ArmLink(self.rospy, namespace, cp_message, jaw)
        self._links.append(link)
        return link

    def stereo(self, topics: dict[str, str], tolerance_s: float, with_info: bool) -> Ros1StereoLink:
        link = Ros1StereoLink(self.rospy, topics, tolerance_s, with_info)
        self._links.append(link)
        return link

    def now(self) -> float:
        return self.rospy.get_time()

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            self.rospy.sleep(duration_s)

    def uses_sim_time(self) -> bool:
        from rospy.rostime import is_wallclock

        return not is_wallclock()

    def param(self, name: str, default=None):
        return self.rospy.get_param(name, default)

    def node_alive(self, name: str, timeout_s: float = 1.0) -> bool:
        """``name`` is registered with the master and its node answers ``getPid`` (as ``rosnode ping``)."""
        import rosgraph

        caller = self.rospy.get_name()
        try:
            uri = rosgraph.Master(caller, master_uri=self.master).lookupNode(name)
            answer: Any = xmlrpc.client.ServerProxy(uri, transport=_TimeoutTransport(timeout_s)).getPid(caller)
            code, _status, _pid = answer  # the ROS master API's (code, status message, value)
        except Exception:  # noqa: BLE001 - unknown to the master, refused, timed out: not alive
            return False
        return code == 1

    def close(self) -> None:
        for link in self._links:
            link.close()
        self._links = []
