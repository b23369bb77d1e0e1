"""Options of the dVRK backend (``setup.backends.dvrk``).

Two time bases: **communication** limits (watchdog, acknowledgement, camera frames, first contact)
are wall-clock seconds, since they watch a link; **motion** timeouts follow ROS time (the
simulator's ``/clock`` when ``/use_sim_time`` is set, else wall time), since they watch the arm.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, StringConstraints

from spm.diagnostics import did_you_mean
from spm.model.workflow import Id, StrictModel

if TYPE_CHECKING:
    from spm.model.workflow import SetupSpec

Topic = Annotated[str, StringConstraints(pattern=r"^/[A-Za-z0-9_/]*$")]
"""An absolute ROS name."""


class ArmOptions(StrictModel):
    """One arm of ``setup.arms`` on the robot."""

    namespace: Topic | None = None
    """The arm's ROS namespace, e.g. ``/PSM1`` (default: ``/`` + the arm's name in capitals)."""
    jaw: bool = True
    """The tool has a jaw (``jaw/measured_js``, ``jaw/move_jp``)."""


class CameraOptions(StrictModel):
    """One camera of ``setup.cameras``: two ROS image topics, or two local OpenCV devices."""

    source: Literal["ros", "opencv"] = "ros"
    left_topic: Topic | None = None
    """sensor_msgs/Image of the left view (default ``/<camera>/left/image_raw``)."""
    right_topic: Topic | None = None
    left_info_topic: Topic | None = None
    """sensor_msgs/CameraInfo of the left view (default ``/<camera>/left/camera_info``)."""
    right_info_topic: Topic | None = None
    use_camera_info: bool = True
    """Derive the camera's calibration from CameraInfo when ``setup.cameras.<camera>.calibration``
    is not given."""
    rectified: bool = True
    """The images are already rectified (``image_rect``; the calibration is then the rectified
    pinhole of the P matrices); false: raw images, calibrated from K, D, R, P."""
    sync_tolerance_s: Annotated[float, Field(ge=0, le=1)] = 0.005
    """Left and right images whose header stamps differ by at most this much form a pair."""
    left_device: int | str | None = None
    """OpenCV device index or path/URL of the left view (``source: opencv``)."""
    right_device: int | str | None = None

    def topics(self, camera: str) -> dict[str, str]:
        base = f"/{camera}"
        return {
            "left": self.left_topic or f"{base}/left/image_raw",
            "right": self.right_topic or f"{base}/right/image_raw",
            "left_info": self.left_info_topic or f"{base}/left/camera_info",
            "right_info": self.right_info_topic or f"{base}/right/camera_info",
        }


class DvrkOptions(StrictModel):
    """``setup.backends.dvrk``: how to reach the arms and cameras, and the safety margins."""

    ros: Literal[1, 2] | None = None
    """The ROS of the robot: 1 (rospy) or 2 (rclpy, ``make ros2``). None: ``$ROS_VERSION`` (set by
    a ROS setup script, as the CRTK Python client reads it), else 1."""
    transport: Literal["ros1", "ros2"] | None = None
    """The middleware by name (overrides ``ros``)."""
    dvrk_version: Annotated[str, StringConstraints(pattern=r"^2\.\d+$")] = "2.2"
    """2.2 and later publish ``*_cp`` as geometry_msgs/PoseStamped, 2.0 and 2.1 as TransformStamped."""
    arms: dict[Id, ArmOptions] = {}
    """Per arm of ``setup.arms``; arms not listed use the defaults."""
    home: bool = False
    """Enable and home the arms at start (the robot moves!). False: refuse to start unless every arm
    is already ENABLED and homed (from the dVRK console)."""
    watchdog_max_age_s: Annotated[float, Field(gt=0, le=10)] = 0.05
    """``measured_cp`` older than this (wall time since it arrived) is a fault."""
    ack_timeout_s: Annotated[float, Field(gt=0, le=60)] = 0.5
    """A move command must be acknowledged by a busy state within this (wall) time."""
    connect_timeout_s: Annotated[float, Field(gt=0, le=600)] = 5.0
    """Every arm must have published its state within this (wall) time of start."""
    servo_rate_hz: Annotated[float, Field(ge=1, le=10_000)] = 100.0
    """Rate (wall) of the interpolated setpoints streamed on ``servo_cp`` / ``jaw/servo_jp``."""
    goal_tolerance_mm: Annotated[float, Field(gt=0, le=100)] = 1.0
    """A completed move must end within this distance of its goal."""
    jaw_tolerance_deg: Annotated[float, Field(gt=0, le=90)] = 2.0
    cameras: dict[Id, CameraOptions] = {}
    """Per camera of ``setup.cameras``; cameras not listed read the default ROS topics."""
    simulator_ns: Topic | None = "/dvrk_sim"
    """Where ``spm dvrk-sim`` publishes its ground truth (hand-eye, scene depth) as parameters, and
    the name of its node; the backend reports them as simulator truth only while the master uses
    simulated time and that node is registered and answers (a killed simulator's leftovers are
    ignored). null: never read them (a real robot)."""
    nice: Annotated[int, Field(ge=-20, le=19)] | None = None
    """Scheduling priority (Unix nice) of this process while connected (restored at stop), set before the ROS threads
    start; e.g. -10 (needs root or CAP_SYS_NICE; best effort) keeps the 50 ms watchdog from tripping on a loaded
    machine's scheduling delays. None: unchanged."""
    node_name: Annotated[str, StringConstraints(pattern=r"^[A-Za-z][A-Za-z0-9_]*$")] = "spm"

    def check_against(self, setup: SetupSpec) -> list[tuple[tuple, str]]:
        """Every arm and camera configured here is one of ``setup``'s (a misspelt one would leave
        the real one on the defaults; see :meth:`spm.plan.validate.Validator.against_setup`)."""
        return [
            ((field, name), f"unknown {field[:-1]} '{name}'{did_you_mean(name, known)}: not in setup.{field}")
            for field, known in (("arms", setup.arms), ("cameras", setup.cameras))
            for name in getattr(self, field)
            if name not in known
        ]

    def transport_name(self) -> Literal["ros1", "ros2"]:
        """``transport``, else ``ros``, else ``$ROS_VERSION`` (2 -> ros2), else ros1."""
        import os

        if self.transport:
            return self.transport
        version = self.ros or (2 if os.environ.get("ROS_VERSION", "").strip() == "2" else 1)
        return "ros2" if version == 2 else "ros1"

    def cp_message(self) -> Literal["pose", "transform"]:
        major, minor = (int(p) for p in self.dvrk_version.split("."))
        return "pose" if (major, minor) >= (2, 2) else "transform"

    def namespace(self, arm: str) -> str:
        opts = self.arms.get(arm)
        return (opts.namespace if opts and opts.namespace else f"/{arm.upper()}").rstrip("/")

    def camera(self, name: str) -> CameraOptions:
        return self.cameras.get(name) or CameraOptions()
