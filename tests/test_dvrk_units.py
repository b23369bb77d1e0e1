"""The dVRK backend's parts that need no ROS master: generated crtk_msgs, conversions, options,
calibration from CameraInfo, the simulated PSM's semantics, fault specs, the feeds' clock rules
(busy states and images judged on the publisher's own clock), OpenCV cameras, and the clear errors
without ROS."""

from __future__ import annotations

import io
import math
import os
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT
from dvrk_support import require_ros

from spm.backend import State
from spm.geometry import Pose, rotation_rpy
from spm_builtins.backends import quaternion
from spm_builtins.backends.dvrk.calibration import from_camera_info, rectified_info
from spm_builtins.backends.dvrk.feed import ArmFeed, OpState, StereoFeed
from spm_builtins.backends.dvrk.motion import busy_ack
from spm_builtins.backends.dvrk.options import DvrkOptions
from spm_builtins.backends.dvrk.sim import faults
from spm_builtins.backends.dvrk.sim.psm import SimPSM, home_pose


# -- crtk_msgs ----------------------------------------------------------------------------------
def test_crtk_messages_have_the_md5_of_a_real_crtk_msgs_build():
    require_ros()
    from spm_builtins.backends.dvrk.ros1.crtk_msgs import OperatingState, StringStamped

    assert OperatingState()._md5sum == "b1bd4021639d9d9c5fbfff78d6ff3158"
    assert StringStamped()._md5sum == "5e3e46086181199270f1ac3a28a5977f"
    assert OperatingState()._type == "crtk_msgs/OperatingState"


def test_crtk_operating_state_serialises_and_back():
    require_ros()
    from spm_builtins.backends.dvrk.ros1.crtk_msgs import OperatingState

    cls = OperatingState()
    msg = cls(state="ENABLED", is_homed=True, is_busy=False)
    msg.header.stamp.secs, msg.header.stamp.nsecs = 12, 500
    buf = io.BytesIO()
    msg.serialize(buf)
    back = cls().deserialize(buf.getvalue())
    assert (back.state, back.is_homed, back.is_busy, back.header.stamp.secs, back.header.stamp.nsecs) == ("ENABLED", True, False, 12, 500)


# -- conversions --------------------------------------------------------------------------------
@pytest.mark.parametrize("rpy", [(0, 0, 0), (math.pi, 0, 0), (0.3, -1.2, 2.9), (3.1, 0.1, -3.1), (0, math.pi / 2, 0)])
def test_quaternion_round_trip(rpy):
    r = rotation_rpy(*rpy)
    assert np.allclose(quaternion.to_matrix(*quaternion.from_matrix(r)), r, atol=1e-12)


def test_slerp_ends_and_middle():
    a, b = rotation_rpy(0, 0, 0), rotation_rpy(0, 0, 1.0)
    assert np.allclose(quaternion.slerp(a, b, 0.0), a) and np.allclose(quaternion.slerp(a, b, 1.0), b)
    assert np.allclose(quaternion.slerp(a, b, 0.5), rotation_rpy(0, 0, 0.5), atol=1e-12)


def test_pose_and_image_messages_round_trip():
    require_ros()
    from geometry_msgs.msg import PoseStamped, TransformStamped
    from sensor_msgs.msg import Image

    from spm_builtins.backends.dvrk.ros1 import convert

    pose = Pose(np.array([0.01, -0.02, -0.1]), rotation_rpy(0.2, -0.4, 1.0))
    for cls in (PoseStamped, TransformStamped):
        back = convert.pose_from_msg(convert.fill_pose(cls(), pose))
        assert np.allclose(back.position, pose.position) and np.allclose(back.rotation, pose.rotation, atol=1e-12)
    img = np.random.default_rng(0).integers(0, 255, (6, 5, 3), dtype=np.uint8)
    msg = convert.bgr_to_image(Image(), img)
    assert np.array_equal(convert.image_to_bgr(msg), img)
    msg.encoding = "rgb8"
    assert np.array_equal(convert.image_to_bgr(msg), img[:, :, ::-1])
    msg.encoding = "16UC1"
    with pytest.raises(ValueError, match="16UC1"):
        convert.image_to_bgr(msg)


# -- options and calibration ---------------------------------------------------------------------
def test_options_defaults_follow_the_dvrk():
    o = DvrkOptions()
    assert o.watchdog_max_age_s == 0.05 and o.home is False
    assert o.namespace("psm1") == "/PSM1" and o.cp_message() == "pose"
    assert DvrkOptions(dvrk_version="2.1").cp_message() == "transform" and DvrkOptions(dvrk_version="2.0").cp_message() == "transform"
    assert DvrkOptions(arms={"psm1": {"namespace": "/robot/PSM1/"}}).namespace("psm1") == "/robot/PSM1"
    assert o.camera("stereo").topics("stereo")["left"] == "/stereo/left/image_raw"


def test_calibration_from_rectified_camera_info_is_the_pinhole_pair():
    from spm.perception.calibration import StereoCalibration

    left, right = rectified_info(640, 480, 1200.0, 50.0, "left"), rectified_info(640, 480, 1200.0, 50.0, "right")
    calib = from_camera_info(left, right, rectified=True)
    want = StereoCalibration.rectified_pinhole((640, 480), 1200.0, 50.0)
    assert calib.image_size == [640, 480]
    assert np.allclose(calib.P2, want.P2) and np.allclose(calib.Q, want.Q) and np.allclose(calib.T_mm, [-50.0, 0, 0])


def test_calibration_from_raw_camera_info_recovers_the_stereo_transform():
    # a right camera rotated 2 deg about y and 48 mm to the side: rectification R1, R2 as OpenCV gives
    import cv2

    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    R = cv2.Rodrigues(np.array([0.0, math.radians(2), 0.0]))[0]
    T = np.array([-48.0, 0.5, 0.0])
    R1, R2, P1, P2, _Q, _a, _b = cv2.stereoRectify(K, np.zeros(5), K, np.zeros(5), (640, 480), R, (T / 1000.0).reshape(3, 1), alpha=0)
    info = lambda Rr, P: {"width": 640, "height": 480, "D": [0.0] * 5, "K": K.tolist(), "R": Rr.tolist(), "P": P.tolist()}
    calib = from_camera_info(info(R1, P1), info(R2, P2), rectified=False)
    assert np.allclose(calib.R, R, atol=1e-9) and np.allclose(calib.T_mm, T, atol=1e-6)
    with pytest.raises(ValueError, match="right camera"):
        from_camera_info(info(R2, P2), info(R1, P1), rectified=False)


# -- the simulated PSM ---------------------------------------------------------------------------
def _psm(**kw) -> SimPSM:
    return SimPSM("PSM1", home_pose([0.0, 0.0, -0.04]), **kw)


def _drain(p: SimPSM) -> list:
    out = list(p.outbox)
    p.outbox.clear()
    return out


def test_sim_psm_homes_then_engages_the_tool():
    p = _psm(ready=False, homing_s=1.0, engage_s=0.5)
    assert p.state == State.DISABLED and not p.is_homed
    p.state_command("home", 0.0)
    assert ("warning", "PSM1: cannot home while DISABLED") in _drain(p)
    p.state_command("enable", 0.0)
    p.state_command("home", 0.0)
    assert p.is_busy and not p.is_homed
    p.move_cp(home_pose([0.0, 0.01, -0.05]), 0.1)
    assert ("goal_reached", False) in _drain(p)  # refused while homing
    p.tick(1.0)
    assert p.is_homed and p.is_busy and not p.engaged
    p.move_cp(home_pose([0.0, 0.01, -0.05]), 1.1)
    events = _drain(p)
    assert ("goal_reached", False) in events and any("tool not engaged" in str(v) for _k, v in events)
    p.tick(1.5)
    assert p.engaged and not p.is_busy


def test_sim_psm_without_tool_refuses_cartesian_commands():
    p = _psm(ready=False, tool=False)
    p.state_command("enable", 0.0)
    p.state_command("home", 0.0)
    p.tick(5.0)
    assert p.is_homed and not p.is_busy and not p.engaged
    p.move_cp(home_pose([0.0, 0.0, -0.05]), 5.1)
    assert ("goal_reached", False) in _drain(p)


def test_sim_psm_moves_at_its_speed_with_busy_and_goal_reached():
    p = _psm(move_speed_m_s=0.01)
    _drain(p)
    goal = home_pose([0.0, 0.0, -0.05])
    p.move_cp(goal, 0.0)
    assert p.is_busy and _drain(p) == [("operating_state", None)]
    p.tick(0.5)
    assert p.is_busy and abs(p.pose.position[2] + 0.045) < 1e-9
    p.tick(1.0)
    assert not p.is_busy and np.allclose(p.pose.position, goal.position)
    assert _drain(p) == [("operating_state", None), ("goal_reached", True)]
    assert len(p.joints()) == 6 and abs(p.joints()[2] - (0.05 - 0.0091)) < 1e-9


def test_sim_psm_turns_in_place_at_its_angular_speed():
    p = _psm(angular_speed_rad_s=math.radians(30))
    _drain(p)
    start = p.pose
    goal = Pose(start.position.copy(), start.rotation @ rotation_rpy(0, 0, math.radians(60)))  # a wrist roll, same position
    p.move_cp(goal, 0.0)
    p.tick(1.0)
    assert p.is_busy and abs(math.degrees(start.angle_to(p.pose)) - 30.0) < 1e-6 and p.pose.distance_to(start) < 1e-12
    p.tick(2.0)
    assert not p.is_busy and p.pose.angle_to(goal) < 1e-9
    assert _drain(p) == [("operating_state", None), ("operating_state", None), ("goal_reached", True)]


def test_sim_psm_refuses_unreachable_goals_and_jaw_limits():
    p = _psm()
    _drain(p)
    p.move_cp(home_pose([0.0, 0.0, -0.30]), 0.0)  # insertion beyond 0.24 m
    events = _drain(p)
    assert ("goal_reached", False) in events and any("insertion" in str(v) for _k, v in events) and not p.is_busy
    p.jaw_move_jp(2.0, 0.0)
    assert ("goal_reached", False) in _drain(p)


def test_sim_psm_jaw_opening_reports_once():
    p = _psm()
    opened = []
    p.on_jaw_opened = lambda psm, angle: opened.append(angle)
    p.jaw_servo_jp(0.4, 0.0)
    p.jaw_move_jp(0.5, 0.0)
    p.tick(1.0)
    p.jaw_move_jp(0.0, 1.0)
    p.tick(2.0)
    assert opened == [0.5]


def test_sim_psm_faults():
    p = _psm()
    p.move_cp(home_pose([0.0, 0.0, -0.06]), 0.0)
    _drain(p)
    p.inject("fault", 0.1)
    assert p.state == State.FAULT and not p.is_busy and ("error", "PSM1: simulated fault (injected)") in _drain(p)
    p.state_command("enable", 0.2)
    assert p.state == State.FAULT
    p.inject("reset", 0.3)
    assert p.state == State.DISABLED and not p.is_homed
    p.inject("stale", 0.3)
    assert not p.publishing
    p.inject("fresh", 0.3)
    p.inject("drop", 0.3)
    p.state_command("enable", 0.3)
    p.state_command("home", 0.3)
    p.tick(5.0)
    _drain(p)
    p.move_cp(home_pose([0.0, 0.0, -0.05]), 5.0)
    assert not p.is_busy and _drain(p) == []  # dropped: no answer at all
    p.move_cp(home_pose([0.0, 0.0, -0.05]), 5.0)
    assert p.is_busy
    p.inject("replay", 5.5)
    assert p.frozen["t"] == 5.5 and p.frozen["pose"] is p.pose
    p.inject("unstamped", 5.5)
    assert p.unstamped
    p.inject("fresh", 5.6)
    assert p.frozen is None and p.unstamped  # until reset
    p.inject("reset", 5.7)
    assert not p.unstamped


def test_fault_specs():
    t = faults.parse("psm1:fault@3")
    assert (t.arm, t.kind, t.at_command, t.after_s) == ("psm1", "fault", 3, None)
    assert faults.parse("PSM2:stale+2.5").after_s == 2.5
    for bad in ("psm1:explode@1", "psm1:fault"):
        with pytest.raises(ValueError, match="ARM:KIND"):
            faults.parse(bad)
    with pytest.raises(ValueError, match="from 1"):
        faults.parse("psm1:drop@0")
    assert faults.parse_inject("PSM1 fault") == ("psm1", "fault")
    with pytest.raises(ValueError):
        faults.parse_inject("psm1")


# -- the feeds: each publisher's stamps against its own --------------------------------------------
def _op(busy: bool) -> OpState:
    return OpState(State.ENABLED, True, busy)


def test_a_busy_state_answers_a_command_on_the_arms_own_clock():
    feed = ArmFeed()  # the robot PC's clock is 1000 s behind ours: its stamps are never compared with ours
    feed.put_operating_state(_op(False), 5.0)
    mark = feed.mark()
    assert busy_ack(feed, mark) is None
    feed.put_operating_state(_op(True), 4.0)  # older than the state before the command: not its answer
    assert busy_ack(feed, mark) is None
    feed.put_operating_state(_op(True), 5.0)  # the same tick of a simulator
    assert busy_ack(feed, mark).seq == feed.seq()
    unstamped = ArmFeed()  # a console that leaves every stamp at 0: arrival order decides
    unstamped.put_operating_state(_op(True), 0.0)
    unstamped.put_operating_state(_op(False), 0.0)
    mark = unstamped.mark()
    assert busy_ack(unstamped, mark) is None  # the busy state before the command does not count
    unstamped.put_operating_state(_op(True), 0.0)
    assert busy_ack(unstamped, mark) is not None


def test_a_measured_cp_whose_stamp_does_not_advance_is_not_kept():
    feed = ArmFeed()
    pose = Pose.from_position([0.0, 0.0, -0.04])
    feed.put_measured_cp(pose, 1.0)
    first = feed.measured_cp
    feed.put_measured_cp(pose, 1.0)
    feed.put_measured_cp(pose, 0.5)
    assert feed.measured_cp is first and feed.cp_repeats == 2  # the watchdog ages ``first``
    feed.put_measured_cp(pose, 1.01)
    assert feed.measured_cp.seq > first.seq and feed.cp_repeats == 0


def _ros_camera(feed: StereoFeed):
    from spm.model.workflow import CameraConfig
    from spm_builtins.backends.dvrk.camera import RosStereoCamera
    from spm_builtins.backends.dvrk.clock import TransportClock
    from spm_builtins.backends.dvrk.options import CameraOptions

    return RosStereoCamera("stereo", SimpleNamespace(feed=feed), CameraConfig(image_size_px=[32, 24]), CameraOptions(), TransportClock())


def _put_pair(feed: StereoFeed, value: int, stamp_s: float, delay_s: float = 0.0) -> None:
    time.sleep(delay_s)
    for side in ("left", "right"):
        feed.put_image(side, np.full((24, 32, 3), value, np.uint8), stamp_s)


@pytest.mark.parametrize("stamps", [(50.0, 50.0, 50.1), (0.0, 0.0, 0.0)], ids=["camera-clock-behind-ours", "unstamped"])
def test_a_ros_camera_returns_the_first_pair_after_the_call(stamps):
    # our clock reads 0 here (an unattached clock) or far ahead; only the camera's stamps are compared
    before, resent, after = stamps
    feed = StereoFeed(0.005)
    cam = _ros_camera(feed)
    _put_pair(feed, 1, before)  # buffered before the call: taken before the arm stopped

    def send() -> None:
        if before:  # a camera that stamps: a copy of the old pair re-sent after the call does not count
            _put_pair(feed, 2, resent, 0.05)
        _put_pair(feed, 3, after, 0.05)

    sender = threading.Thread(target=send)
    sender.start()
    frame = cam.get_stereo(2.0)
    sender.join()
    assert frame.left[0, 0, 0] == 3 and frame.right[0, 0, 0] == 3  # not the old pair, nor its re-sent copy


# -- OpenCV cameras --------------------------------------------------------------------------------
def _videos(tmp_path, values=(60, 180)) -> list[str]:
    """Two 2-frame 64 x 48 MJPG files, uniform grey ``values`` (left, right)."""
    import cv2

    paths = []
    for side, value in zip(("left", "right"), values):
        path = tmp_path / f"{side}.avi"
        out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
        for _ in range(2):
            out.write(np.full((48, 64, 3), value, np.uint8))
        out.release()
        paths.append(str(path))
    return paths


def test_opencv_stereo_camera_reads_two_devices(tmp_path):
    from spm.backend import NoFrame
    from spm.model.workflow import CameraConfig
    from spm_builtins.backends.dvrk.camera import OpenCvStereoCamera
    from spm_builtins.backends.dvrk.clock import TransportClock
    from spm_builtins.backends.dvrk.options import CameraOptions

    paths = _videos(tmp_path)
    cam = OpenCvStereoCamera("stereo", CameraConfig(image_size_px=[64, 48]), CameraOptions(source="opencv", left_device=paths[0], right_device=paths[1]), TransportClock())
    cam.open()
    frame = cam.get_stereo(1.0)
    assert frame.left.shape == (48, 64, 3) and abs(int(frame.left.mean()) - 60) < 5 and abs(int(frame.right.mean()) - 180) < 5
    cam.get_stereo(1.0)
    with pytest.raises(NoFrame, match="no frame"):
        cam.get_stereo(1.0)
    cam.close()
    wrong = OpenCvStereoCamera("stereo", CameraConfig(image_size_px=[640, 480]), CameraOptions(source="opencv", left_device=paths[0], right_device=paths[1]), TransportClock())
    wrong.open()
    with pytest.raises(NoFrame, match="image_size_px"):
        wrong.get_stereo(1.0)


def test_opencv_camera_releases_the_left_device_when_the_right_fails(tmp_path, monkeypatch):
    import cv2

    from spm.backend import BackendError
    from spm.model.workflow import CameraConfig
    from spm_builtins.backends.dvrk.camera import OpenCvStereoCamera
    from spm_builtins.backends.dvrk.clock import TransportClock
    from spm_builtins.backends.dvrk.options import CameraOptions

    opened = []
    real = cv2.VideoCapture
    monkeypatch.setattr(cv2, "VideoCapture", lambda *a: opened.append(real(*a)) or opened[-1])  # the real captures, recorded
    left, _right = _videos(tmp_path)
    cam = OpenCvStereoCamera("stereo", CameraConfig(image_size_px=[64, 48]), CameraOptions(source="opencv", left_device=left, right_device=str(tmp_path / "none.avi")), TransportClock())
    with pytest.raises(BackendError, match="cannot open the right device"):
        cam.open()
    assert cam.caps == [] and len(opened) == 2 and not any(cap.isOpened() for cap in opened)


# -- without ROS ---------------------------------------------------------------------------------
NO_ROS = (
    "import sys; sys.path[:] = [p for p in sys.path if not p.startswith('/usr/lib/python3/dist-packages')]; "
    "from spm.cli.main import main; sys.exit(main(sys.argv[1:]))"
)


def _without_ros(*args, env=None):
    full = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-c", NO_ROS, *args], cwd=ROOT, env=full, capture_output=True, text=True, timeout=60)


def test_without_ros_plugins_list_dvrk_and_run_says_what_is_missing(tmp_path):
    res = _without_ros("plugins")
    assert res.returncode == 0, res.stderr
    assert "backend: dvrk" in res.stdout and "command: dvrk-sim" in res.stdout
    res = _without_ros("run", "workflows/cholecystectomy.yaml", "--backend", "dvrk", "--out", str(tmp_path / "run"), "-q")
    assert res.returncode == 1
    assert "ROS 1 is not installed" in res.stderr and "make ros" in res.stderr and "rospy" in res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    res = _without_ros("dvrk-sim")
    assert res.returncode == 2 and "ROS 1 is not installed" in res.stderr and "Traceback" not in res.stderr
