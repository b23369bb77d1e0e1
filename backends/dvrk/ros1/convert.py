"""ROS 1 messages <-> plain data (SI; poses in the arm's base frame; images BGR uint8).

Images are decoded with numpy from ``data`` and ``step`` (no cv_bridge; never ``rospy.numpy_msg``,
which breaks with numpy >= 2.3).
"""

from __future__ import annotations

import numpy as np

from spm.geometry import Pose
from spm_builtins.backends import quaternion

ENCODINGS = ("bgr8", "rgb8", "mono8", "bgra8", "rgba8")


def stamp_s(header) -> float:
    return header.stamp.secs + header.stamp.nsecs * 1e-9


def pose_from_msg(msg) -> Pose:
    """geometry_msgs/PoseStamped (dVRK 2.2+) or TransformStamped (2.0/2.1) -> Pose."""
    if hasattr(msg, "pose"):
        p, q = msg.pose.position, msg.pose.orientation
    else:
        p, q = msg.transform.translation, msg.transform.rotation
    return Pose(np.array([p.x, p.y, p.z], float), quaternion.to_matrix(q.x, q.y, q.z, q.w))


def fill_pose(msg, pose: Pose):
    """Write ``pose`` into a PoseStamped or TransformStamped ``msg`` (header untouched)."""
    x, y, z, w = quaternion.from_matrix(pose.rotation)
    if hasattr(msg, "pose"):
        p, q = msg.pose.position, msg.pose.orientation
    else:
        p, q = msg.transform.translation, msg.transform.rotation
    p.x, p.y, p.z = (float(v) for v in pose.position)
    q.x, q.y, q.z, q.w = x, y, z, w
    return msg


def image_to_bgr(msg) -> np.ndarray:
    """sensor_msgs/Image -> H x W x 3 uint8 BGR; ValueError naming an unsupported encoding."""
    enc = msg.encoding.lower()
    if enc not in ENCODINGS:
        raise ValueError(f"image encoding {msg.encoding!r} not supported (use one of {', '.join(ENCODINGS)})")
    channels = {"mono8": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4}[enc]
    h, w = msg.height, msg.width
    buf = np.frombuffer(msg.data, dtype=np.uint8)
    if msg.step < w * channels or buf.size < msg.step * h:
        raise ValueError(f"image {w}x{h} {enc}: step {msg.step} and {buf.size} bytes do not fit")
    img = buf[: msg.step * h].reshape(h, msg.step)[:, : w * channels].reshape(h, w, channels)
    if enc == "bgr8":
        return img.copy()
    if enc == "rgb8":
        return img[:, :, ::-1].copy()
    if enc == "mono8":
        return np.repeat(img, 3, axis=2)
    if enc == "bgra8":
        return img[:, :, :3].copy()
    return img[:, :, 2::-1].copy()


def bgr_to_image(msg, img: np.ndarray):
    """Fill sensor_msgs/Image ``msg`` with a BGR uint8 image (header untouched)."""
    h, w = img.shape[:2]
    msg.height, msg.width, msg.encoding, msg.is_bigendian, msg.step = h, w, "bgr8", 0, w * 3
    msg.data = np.ascontiguousarray(img, dtype=np.uint8).tobytes()
    return msg


def info_to_dict(msg) -> dict:
    """sensor_msgs/CameraInfo -> {width, height, distortion_model, D, K (3x3), R (3x3), P (3x4)}."""
    return {
        "width": int(msg.width),
        "height": int(msg.height),
        "distortion_model": msg.distortion_model,
        "D": [float(v) for v in msg.D],
        "K": np.array(msg.K, float).reshape(3, 3).tolist(),
        "R": np.array(msg.R, float).reshape(3, 3).tolist(),
        "P": np.array(msg.P, float).reshape(3, 4).tolist(),
    }


def fill_info(msg, info: dict):
    msg.width, msg.height = info["width"], info["height"]
    msg.distortion_model = info.get("distortion_model", "plumb_bob")
    msg.D = list(info.get("D", [0.0] * 5))
    msg.K = list(np.asarray(info["K"], float).ravel())
    msg.R = list(np.asarray(info["R"], float).ravel())
    msg.P = list(np.asarray(info["P"], float).ravel())
    return msg
