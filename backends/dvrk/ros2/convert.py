"""ROS 2 messages <-> plain data (SI; poses in the arm's base frame; images BGR uint8).

Poses have the same fields in ROS 1 and ROS 2 (:func:`pose_from_msg`, :func:`fill_pose` are
ROS 1's). What differs: ``builtin_interfaces/Time`` is ``sec``/``nanosec``; CameraInfo's matrices
are ``d``, ``k``, ``r``, ``p``; an image's ``data`` is set from an ``array('B')`` (rclpy checks a
plain ``bytes`` element by element).
"""

from __future__ import annotations

from array import array

import numpy as np

from spm_builtins.backends.dvrk.ros1.convert import ENCODINGS, fill_pose, image_to_bgr, pose_from_msg

__all__ = ["ENCODINGS", "fill_pose", "pose_from_msg", "image_to_bgr", "stamp_s", "time_msg", "bgr_to_image", "info_to_dict", "fill_info"]


def stamp_s(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def time_msg(t_s: float):
    """builtin_interfaces/Time of ``t_s`` seconds (>= 0)."""
    from builtin_interfaces.msg import Time

    ns = max(0, int(round(t_s * 1e9)))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def bgr_to_image(msg, img: np.ndarray):
    """Fill sensor_msgs/Image ``msg`` with a BGR uint8 image (header untouched)."""
    h, w = img.shape[:2]
    msg.height, msg.width, msg.encoding, msg.is_bigendian, msg.step = h, w, "bgr8", 0, w * 3
    msg.data = array("B", np.ascontiguousarray(img, dtype=np.uint8).tobytes())
    return msg


def info_to_dict(msg) -> dict:
    """sensor_msgs/CameraInfo -> {width, height, distortion_model, D, K (3x3), R (3x3), P (3x4)}."""
    return {
        "width": int(msg.width),
        "height": int(msg.height),
        "distortion_model": msg.distortion_model,
        "D": [float(v) for v in msg.d],
        "K": np.array(msg.k, float).reshape(3, 3).tolist(),
        "R": np.array(msg.r, float).reshape(3, 3).tolist(),
        "P": np.array(msg.p, float).reshape(3, 4).tolist(),
    }


def fill_info(msg, info: dict):
    msg.width, msg.height = int(info["width"]), int(info["height"])
    msg.distortion_model = info.get("distortion_model", "plumb_bob")
    msg.d = [float(v) for v in info.get("D", [0.0] * 5)]
    msg.k = [float(v) for v in np.asarray(info["K"], float).ravel()]
    msg.r = [float(v) for v in np.asarray(info["R"], float).ravel()]
    msg.p = [float(v) for v in np.asarray(info["P"], float).ravel()]
    return msg
