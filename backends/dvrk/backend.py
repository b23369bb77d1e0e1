"""The dVRK backend: the workflow's arms and cameras on a real (or simulated) dVRK.

``create`` builds nothing that talks; :meth:`DvrkBackend.start` connects (ROS node, topics), checks
that every arm of the setup publishes its state and listens to its commands, and, unless
``home: true``, refuses to start when an arm is not ENABLED and homed. The clock is ROS time from
the moment of connection. Calibration: a camera's comes from its CameraInfo topics when
``setup.cameras.<camera>.calibration`` is not given. Hand-eye: from ``setup.hand_eye`` files on a
real robot; ``spm dvrk-sim`` publishes its true transforms as parameters under ``simulator_ns``,
which this backend reports as simulator truth only when they are there, the master uses
simulated time, and a live node of that name (the simulator's) is registered: parameters left
on the master by a simulator that was killed are never taken for a real robot's calibration.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from spm.backend import BackendError, Capability
from spm_builtins.backends.dvrk.arm import DvrkArm
from spm_builtins.backends.dvrk.camera import OpenCvStereoCamera, RosStereoCamera
from spm_builtins.backends.dvrk.clock import TransportClock
from spm_builtins.backends.dvrk.link import Transport
from spm_builtins.backends.dvrk.plugin import BASE_CAPABILITIES
from spm_builtins.backends.dvrk.priority import NiceChange, restore_nice, set_nice

log = logging.getLogger("spm.dvrk")


def _warn_nice(text: str) -> None:
    log.warning("setup.backends.dvrk.nice: %s", text)


def make_transport(options):
    """The transport of ``options.transport_name()`` (``ros: 1|2``, ``$ROS_VERSION``)."""
    name = options.transport_name()
    if name == "ros1":
        from spm_builtins.backends.dvrk.ros1.transport import Ros1Transport

        return Ros1Transport(options.node_name)
    if name == "ros2":
        from spm_builtins.backends.dvrk.ros2.transport import Ros2Transport

        return Ros2Transport(options.node_name)
    raise BackendError(f"setup.backends.dvrk.transport: unknown transport {name!r}")


class DvrkBackend:
    """The :class:`~spm.backend.Backend` of the dVRK; also a :class:`~spm.backend.CalibrationSource`
    (CameraInfo; hand-eye only from a live simulator) and a :class:`~spm.backend.SimulatorTruth`
    (which answers None unless a live simulator published its truth: ``simulator-truth``). Its arms
    are :class:`~spm.backend.SafeStopBracketing`, its jaws :class:`~spm.backend.GraspSensing`."""

    name = "dvrk"

    def __init__(self, setup, options, seed: int | None = None):
        self.setup = setup
        self.options = options
        self.clock = TransportClock()
        self.transport: Transport | None = None
        """Made by :meth:`start`."""
        self.arms: dict[str, DvrkArm] = {}
        self.cameras: dict = {}
        self.capabilities = BASE_CAPABILITIES
        self.truth: dict = {}
        """What the simulator published under ``simulator_ns`` (empty on a real robot)."""
        self._calibrations: dict = {}
        self._nice: NiceChange | None = None
        """The priority change made at start (:func:`~spm_builtins.backends.dvrk.priority.set_nice`), undone at stop."""

    # -- connection -------------------------------------------------------------------------
    def start(self) -> None:
        opts = self.options
        if opts.nice is not None and self._nice is None:
            self._nice = set_nice(opts.nice, _warn_nice)
        self.transport = transport = make_transport(opts)
        if transport.param("/use_sim_time", False) and not transport.uses_sim_time():
            raise BackendError("/use_sim_time is set but this process's ROS node started before it was (start spm dvrk-sim first)")
        if transport.uses_sim_time():
            deadline = time.monotonic() + opts.connect_timeout_s
            while transport.now() <= 0.0:
                if time.monotonic() > deadline:
                    raise BackendError(f"/use_sim_time is true but nothing published /clock within {opts.connect_timeout_s:g} s")
                time.sleep(0.01)
        self.clock.attach(transport)
        cp = opts.cp_message()
        for name in self.setup.arms:
            arm_opts = opts.arms.get(name)
            ns = opts.namespace(name)
            jaw = arm_opts.jaw if arm_opts else True
            self.arms[name] = DvrkArm(name, ns, transport.arm(ns, cp, jaw), transport, opts, self.clock, jaw)
        for name, config in self.setup.cameras.items():
            cam_opts = opts.camera(name)
            if cam_opts.source == "ros":
                link = transport.stereo(cam_opts.topics(name), cam_opts.sync_tolerance_s, cam_opts.use_camera_info)
                self.cameras[name] = RosStereoCamera(name, link, config, cam_opts, self.clock)
            else:
                cam = OpenCvStereoCamera(name, config, cam_opts, self.clock)
                cam.open()
                self.cameras[name] = cam
        self._wait_arms()
        self._read_truth()
        if transport.uses_sim_time():
            self.capabilities = self.capabilities | {Capability.SIMULATED_TIME}
        for arm in self.arms.values():
            arm.armed_seq = arm.feed.seq()
        if not opts.home:
            for arm in self.arms.values():
                arm._require_ready()

    def _wait_arms(self) -> None:
        deadline = time.monotonic() + self.options.connect_timeout_s
        for name, arm in self.arms.items():
            topics = {"measured_cp": lambda a=arm: a.feed.measured_cp, "operating_state": lambda a=arm: a.feed.op_state}
            if arm.jaw is not None:
                topics["jaw/measured_js"] = lambda a=arm: a.feed.jaw_js
            left = max(0.0, deadline - time.monotonic())
            arm.feed.wait(lambda topics=topics: all(get() is not None for get in topics.values()), left)
            missing = [f"{arm.namespace}/{t}" for t, get in topics.items() if get() is None]
            if missing:
                raise BackendError(
                    f"arm {name}: nothing received on {', '.join(missing)} within {self.options.connect_timeout_s:g} s: is the dVRK console "
                    f"(or spm dvrk-sim) running with namespace {arm.namespace} on this ROS network (ROS 1 master, or ROS 2 domain)? (setup.backends.dvrk.arms.{name}.namespace)"
                )
            unheard = arm.link.wait_connected(max(0.0, deadline - time.monotonic()))
            if unheard:
                raise BackendError(f"arm {name}: nobody subscribes to {', '.join(unheard)}: the arm would not hear its commands")

    def _read_truth(self) -> None:
        """Take the simulator's parameters as truth, only from a live simulator (see the module doc)."""
        ns = self.options.simulator_ns
        if not ns:
            return
        name = ns.rstrip("/")
        transport = self.transport
        assert transport is not None  # start() made it before reading the simulator's truth
        truth = transport.param(name, None)
        if not (isinstance(truth, dict) and truth):
            return
        if transport.param("/use_sim_time", False) is not True:
            log.warning("parameters under %s ignored: the master does not use simulated time (left there by a simulator that stopped?)", name)
            return
        if not transport.node_alive(name):
            log.warning("parameters under %s ignored: no live node %s on the master (left there by a simulator that was killed?)", name, name)
            return
        self.truth = truth
        self.capabilities = self.capabilities | {Capability.SIMULATOR_TRUTH}
        log.info("simulator truth found under %s: reporting its hand-eye and scene depth", ns)

    def stop(self) -> None:
        """Hold and close every arm, close the cameras and the transport, restore the priority."""
        for arm in self.arms.values():
            arm.close()
        for cam in self.cameras.values():
            if hasattr(cam, "close"):
                cam.close()
        if self.transport is not None:
            self.transport.close()
        restore_nice(self._nice, _warn_nice)
        self._nice = None

    # -- what the backend knows -------------------------------------------------------------
    def camera_calibration(self, camera: str):
        """From the camera's two CameraInfo topics (waiting up to ``connect_timeout_s``), else None."""
        if camera in self._calibrations:
            return self._calibrations[camera]
        cam = self.cameras.get(camera)
        if not isinstance(cam, RosStereoCamera) or not cam.options.use_camera_info:
            return None
        infos = cam.info(self.options.connect_timeout_s)
        if infos is None:
            log.warning("camera %s: no CameraInfo on %s / %s", camera, cam.topics["left_info"], cam.topics["right_info"])
            return None
        from spm_builtins.backends.dvrk.calibration import from_camera_info

        try:
            calib = from_camera_info(*infos, rectified=cam.options.rectified)
        except ValueError as exc:
            raise BackendError(f"camera {camera}: CameraInfo on {cam.topics['left_info']} / {cam.topics['right_info']}: {exc}") from None
        self._calibrations[camera] = calib
        return calib

    def hand_eye(self, arm: str, camera: str):
        """The simulator's true camera-to-arm transform ``(R, t_mm)``, p_base = R p_camera + t; None on
        a real robot (use ``setup.hand_eye``, from ``spm calibrate hand-eye``)."""
        entry = (self.truth.get("hand_eye") or {}).get(arm)
        if not entry or camera not in (entry.get("cameras") or []):
            return None
        return np.array(entry["R"], float), np.array(entry["t_mm"], float)

    def scene_depth_mm(self, camera: str) -> float | None:
        """The simulator's scene depth (camera z, mm) for ``camera``; None on a real robot, or when
        the simulator publishes none for that camera."""
        depth = (self.truth.get("scene_depth_mm") or {}).get(camera)
        return None if depth is None else float(depth)
