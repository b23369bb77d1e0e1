"""What the ROS 1 and ROS 2 arm links share: the CRTK state callbacks and commands, on any
middleware whose messages have the CRTK fields (:mod:`spm_builtins.backends.dvrk.ros1.transport`,
:mod:`spm_builtins.backends.dvrk.ros2.transport`). No ROS is imported here.

A subclass sets up its subscriptions (calling the ``_on_*`` callbacks) and its publishers in
``_pubs`` (keyed by topic name: ``move_cp``, ``servo_cp``, ``hold``, ``state_command``,
``jaw/move_jp``, ``jaw/servo_jp``), the message classes, and ``convert`` (the middleware's stamp
conversion); and says how to read the middleware's clock and count a publisher's subscribers.
"""

from __future__ import annotations

import time
from types import ModuleType
from typing import Any

from spm.backend import State
from spm.geometry import Pose
from spm_builtins.backends.dvrk.feed import ArmFeed, OpState


def crtk_state(text: str) -> State:
    """CRTK's ``operating_state.state`` text -> :class:`State`; an unknown state is FAULT (not one to move in)."""
    try:
        return State(text.upper())
    except ValueError:
        return State.FAULT


class CrtkArmLink:
    """The state one arm namespace publishes, into :attr:`feed`; the commands it takes, out."""

    convert: ModuleType
    """The middleware's message conversions (``stamp_s``, ``pose_from_msg``, ``fill_pose``)."""
    ns: str
    feed: ArmFeed
    _pubs: dict[str, Any]
    _cp_type: Any
    _JointState: Any
    _Empty: Any
    _StringStamped: Any

    # -- what the middleware says ------------------------------------------------------------
    def _now_s(self) -> float:
        """The middleware's clock (simulated under ``/use_sim_time``), s."""
        raise NotImplementedError

    def _stamp_now(self) -> Any:
        """A header stamp of now, in the middleware's type."""
        raise NotImplementedError

    def _subscribers(self, publisher: Any) -> int:
        """How many subscribers ``publisher`` is connected to."""
        raise NotImplementedError

    def _topic(self, name: str) -> str:
        return f"{self.ns}/{name}"

    # -- state in ----------------------------------------------------------------------------
    def _on_measured_cp(self, msg) -> None:
        self.feed.put_measured_cp(self.convert.pose_from_msg(msg), self.convert.stamp_s(msg.header))

    def _on_setpoint_cp(self, msg) -> None:
        self.feed.put_setpoint_cp(self.convert.pose_from_msg(msg), self.convert.stamp_s(msg.header))

    def _on_jaw_js(self, msg) -> None:
        self.feed.put_jaw_js(tuple(float(v) for v in msg.position), self.convert.stamp_s(msg.header))

    def _on_op_state(self, msg) -> None:
        self.feed.put_operating_state(OpState(crtk_state(msg.state), bool(msg.is_homed), bool(msg.is_busy)), self.convert.stamp_s(msg.header))

    def _on_goal_reached(self, msg) -> None:
        self.feed.put_goal_reached(bool(msg.data), self._now_s())

    def _on_text(self, msg, kind: str) -> None:
        self.feed.put_message(kind, msg.data, self._now_s())

    # -- commands out ------------------------------------------------------------------------
    def _stamped(self, msg):
        msg.header.stamp = self._stamp_now()
        return msg

    def state_command(self, command: str) -> None:
        msg = self._stamped(self._StringStamped())
        msg.string = command
        self._pubs["state_command"].publish(msg)

    def move_cp(self, pose: Pose) -> float:
        msg = self.convert.fill_pose(self._stamped(self._cp_type()), pose)
        self._pubs["move_cp"].publish(msg)
        return self.convert.stamp_s(msg.header)

    def servo_cp(self, pose: Pose) -> None:
        self._pubs["servo_cp"].publish(self.convert.fill_pose(self._stamped(self._cp_type()), pose))

    def _jaw(self, topic: str, angle_rad: float) -> float:
        msg = self._stamped(self._JointState())
        msg.position = [float(angle_rad)]
        self._pubs[topic].publish(msg)
        return self.convert.stamp_s(msg.header)

    def jaw_move_jp(self, angle_rad: float) -> float:
        return self._jaw("jaw/move_jp", angle_rad)

    def jaw_servo_jp(self, angle_rad: float) -> None:
        self._jaw("jaw/servo_jp", angle_rad)

    def hold(self) -> None:
        self._pubs["hold"].publish(self._Empty())

    def wait_connected(self, timeout_s: float) -> list[str]:
        """Wait (wall) until every command topic has a subscriber; returns those still without one."""
        deadline = time.monotonic() + timeout_s
        while True:
            missing = [name for name, p in self._pubs.items() if self._subscribers(p) == 0]
            if not missing or time.monotonic() > deadline:
                return [self._topic(m) for m in missing]
            time.sleep(0.01)
