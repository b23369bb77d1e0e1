"""``spm dvrk-sim`` over ROS 2: the same :class:`~spm_builtins.backends.dvrk.sim.node.SimNode` (tick,
commands, faults, arms) on rclpy publishers and subscriptions.

The node is named ``dvrk_sim`` (the backend's ``simulator_ns`` finds it in the graph). Time: it
publishes ``/clock``; the parameters ROS 1 keeps on its master (``/use_sim_time``, the truth under
``/dvrk_sim``) go out as JSON on the transient-local topic
:data:`~spm_builtins.backends.dvrk.ros2.transport.PARAMETERS_TOPIC`. QoS as the transport's
(:func:`~spm_builtins.backends.dvrk.ros2.transport.qos_profiles`): what ROS 1 latches is
transient-local. The receive callbacks run on one executor thread and only queue (as in ROS 1);
the tick publishes.
"""

from __future__ import annotations

import gc
import json
import threading

from spm_builtins.backends.dvrk.ros2 import convert
from spm_builtins.backends.dvrk.ros2.env import activate
from spm_builtins.backends.dvrk.ros2.transport import PARAMETERS_TOPIC, op_state_qos, qos_profiles
from spm_builtins.backends.dvrk.sim.node import NS, SimNode

LATCHED_TOPICS = ("operating_state", "error", "warning", "status")


class Ros2SimNode(SimNode):
    def start(self) -> None:
        activate()
        import rclpy
        from crtk_msgs.msg import OperatingState, StringStamped
        from geometry_msgs.msg import PoseStamped, TransformStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Empty, String

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = node = Node(NS.strip("/"), context=self.context, start_parameter_services=False)
        latched, state, command = qos_profiles()
        cp = PoseStamped if self.cp_message == "pose" else TransformStamped
        self.m = {"cp": cp, "js": JointState, "Bool": Bool, "String": String, "OperatingState": OperatingState}
        self.Clock = Clock
        self.clock_pub = node.create_publisher(Clock, "/clock", state)
        self.pubs, self.subs = {}, []
        for key, (ns, psm) in self.psms.items():
            P = lambda cls, name, ns=ns: node.create_publisher(cls, f"{ns}/{name}", op_state_qos() if name == "operating_state" else latched if name in LATCHED_TOPICS else state)
            self.pubs[key] = {name: P(cls, name) for name, cls in (
                ("measured_cp", cp), ("setpoint_cp", cp), ("measured_js", JointState), ("setpoint_js", JointState),
                ("jaw/measured_js", JointState), ("jaw/setpoint_js", JointState), ("operating_state", OperatingState),
                ("error", String), ("warning", String), ("status", String))}
            self.pubs[key]["goal_reached"] = node.create_publisher(Bool, f"{ns}/goal_reached", command)
            for name, cls, qos in (("move_cp", cp, command), ("servo_cp", cp, command), ("jaw/move_jp", JointState, command),
                                   ("jaw/servo_jp", JointState, command), ("hold", Empty, command), ("state_command", StringStamped, latched)):
                self.subs.append(node.create_subscription(cls, f"{ns}/{name}", lambda msg, a=(key, name): self._cb(msg, a), qos))
            psm.on_move_command = self._on_move_command
        self.subs.append(node.create_subscription(String, f"{NS}/inject", self._on_inject, command))
        truth = dict(self.truth)
        truth["arms"] = {key: ns for key, (ns, _psm) in self.psms.items()}
        truth["rate"] = self.rate
        self.params_pub = node.create_publisher(String, PARAMETERS_TOPIC, latched)
        self._publish_clock()
        self.params_pub.publish(String(data=json.dumps({"/use_sim_time": True, NS: truth})))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(node)
        self._spinning = threading.Event()
        self._spinner = threading.Thread(target=self._spin, name="dvrk-sim-ros2-executor", daemon=True)
        self._spinner.start()
        gc.collect()
        gc.freeze()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _time_msg(self, t_s: float):
        return convert.time_msg(t_s)

    def shutdown(self) -> None:
        """Write the truth file (as ROS 1's), then destroy the node (its parameters go with it)."""
        self._stop.set()
        self._spinner.join(2.0)
        rospy_free = _NoParams()
        self.rospy, rclpy = rospy_free, self.rclpy
        super().shutdown()
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


class _NoParams:
    """What :meth:`SimNode.shutdown` asks of rospy, for a middleware without a parameter server."""

    def has_param(self, _name: str) -> bool:
        return False

    def delete_param(self, _name: str) -> None:
        pass

    def signal_shutdown(self, _why: str) -> None:
        pass
