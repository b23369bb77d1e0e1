"""The process's ROS 1 node: clear errors when ROS is missing or the master is unreachable.

rospy allows one node per process; :func:`ensure_node` starts it once (signals left to spm) and
returns it on later calls. It reads ``ROS_MASTER_URI`` like any ROS node.
"""

from __future__ import annotations

import os
import socket
import threading
from urllib.parse import urlparse

from spm.backend import BackendError

ROS_PACKAGES = "python3-rospy python3-rosmaster python3-std-msgs python3-geometry-msgs python3-sensor-msgs python3-genpy python3-genmsg ros-std-msgs"
_lock = threading.Lock()
_started: str | None = None


class RosUnavailable(BackendError):
    """ROS 1 is not installed or its master cannot be reached."""


def import_ros():
    """``rospy``, or :class:`RosUnavailable` naming the missing module and how to install it."""
    missing = []
    for module in ("rospy", "genpy", "std_msgs.msg", "geometry_msgs.msg", "sensor_msgs.msg", "rosgraph_msgs.msg"):
        try:
            __import__(module)
        except ImportError as exc:
            missing.append(f"{module} ({exc})")
    if missing:
        raise RosUnavailable(
            "ROS 1 is not installed for this Python: cannot import " + ", ".join(missing)
            + f"; run `make ros` (apt-get install {ROS_PACKAGES}, and the venv's .pth line /usr/lib/python3/dist-packages)"
        )
    import rospy

    return rospy


def master_uri() -> str:
    uri = os.environ.get("ROS_MASTER_URI")
    if not uri:
        raise RosUnavailable("ROS_MASTER_URI is not set: export ROS_MASTER_URI=http://HOST:11311 (where roscore or spm dvrk-sim's master runs)")
    return uri


def check_master(timeout_s: float = 2.0) -> str:
    """The master URI, after checking that a ROS master answers there."""
    uri = master_uri()
    parsed = urlparse(uri)
    if parsed.scheme != "http" or not parsed.hostname or not parsed.port:
        raise RosUnavailable(f"ROS_MASTER_URI={uri!r} is not http://HOST:PORT")
    try:
        with socket.create_connection((parsed.hostname, parsed.port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RosUnavailable(f"no ROS master reachable at {uri} ({exc.strerror or exc}): start roscore (or rosmaster --core), or set ROS_MASTER_URI") from None
    import rosgraph

    try:
        rosgraph.Master("/spm_probe", master_uri=uri).getPid()
    except Exception as exc:  # noqa: BLE001 - anything on that port that is not a master
        raise RosUnavailable(f"{uri} answers but is not a ROS master: {exc}") from None
    return uri


def ensure_node(name: str) -> str:
    """Start this process's node (anonymous ``name_<pid>...``) once; returns the master URI."""
    global _started
    rospy = import_ros()
    uri = check_master()
    with _lock:
        if _started is None:
            rospy.init_node(name, anonymous=True, disable_signals=True)
            _started = uri
        elif _started != uri:
            raise RosUnavailable(f"this process's ROS node already talks to {_started}; ROS 1 allows one master per process (now {uri})")
    return uri
