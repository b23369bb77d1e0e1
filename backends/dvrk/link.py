"""The transport-neutral interface between the dVRK backend and a middleware.

A :class:`Transport` maps the CRTK topics of an arm namespace and the image topics of a camera onto
plain data (:mod:`spm_builtins.backends.dvrk.feed`; SI units, :class:`~spm.geometry.Pose` in the arm's base
frame). ROS 1 (rospy) implements it in :mod:`spm_builtins.backends.dvrk.ros1`, ROS 2 (rclpy) in
:mod:`spm_builtins.backends.dvrk.ros2` (``setup.backends.dvrk.ros: 1|2``, or ``$ROS_VERSION``).
"""

from __future__ import annotations

from typing import Protocol

from spm.geometry import Pose
from spm_builtins.backends.dvrk.feed import ArmFeed, StereoFeed


class ArmLink(Protocol):
    """The command topics of one arm (``<ns>/move_cp`` ...); state arrives in its :class:`ArmFeed`."""

    feed: ArmFeed

    def state_command(self, command: str) -> None:
        """``state_command``: enable, disable, home, unhome, pause, resume."""

    def move_cp(self, pose: Pose) -> float:
        """Send ``move_cp``; returns the command's stamp (ROS time, s)."""

    def servo_cp(self, pose: Pose) -> None: ...

    def jaw_move_jp(self, angle_rad: float) -> float: ...

    def jaw_servo_jp(self, angle_rad: float) -> None: ...

    def hold(self) -> None: ...

    def close(self) -> None: ...


class StereoLink(Protocol):
    feed: StereoFeed

    def close(self) -> None: ...


class Transport(Protocol):
    """One connection to the middleware (a ROS node)."""

    def arm(self, namespace: str, cp_message: str, jaw: bool) -> ArmLink:
        """Subscribe to and advertise the CRTK topics of ``namespace``; ``cp_message`` is ``pose``
        (PoseStamped, dVRK 2.2+) or ``transform`` (TransformStamped, 2.0/2.1)."""

    def stereo(self, topics: dict[str, str], tolerance_s: float, with_info: bool) -> StereoLink: ...

    def now(self) -> float:
        """ROS time in s (the simulator's /clock when /use_sim_time is set)."""

    def sleep(self, duration_s: float) -> None:
        """Sleep in ROS time."""

    def uses_sim_time(self) -> bool: ...

    def param(self, name: str, default=None):
        """A parameter of the middleware's parameter server (``default`` when unset)."""

    def node_alive(self, name: str) -> bool:
        """A node named ``name`` is registered and answers (a killed node may stay registered)."""

    def close(self) -> None:
        """Unadvertise and unsubscribe everything this transport created."""
