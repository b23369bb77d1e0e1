"""Making the ROS 2 wheels importable in this process (``make ros2`` installs them beside ROS 1).

``make ros2`` installs the ``ros-jazzy-*`` wheels with ``pip install --prefix <venv>/ros2``, not into
the venv's site-packages: their ``std_msgs``, ``geometry_msgs``, ``sensor_msgs`` and
``rosgraph_msgs`` have the names of ROS 1's (Debian's, which ``make ros`` puts on the venv's path),
so one process can use one ROS, never both. :func:`activate` puts that prefix first on
``sys.path`` and makes its libraries loadable: the wheels expect ``LD_LIBRARY_PATH`` to name
``<prefix>/lib`` when the process starts (their own ``.pth`` re-executes Python for that), so here
the libraries are loaded once, in dependency order, with ``RTLD_LOCAL`` (the extension modules'
dependencies are then found by their sonames) and ``LD_LIBRARY_PATH`` is set for the typesupport
and RMW libraries that rcl looks up by name at run time.

Where the wheels were installed straight into the environment (``pip install ros-jazzy-rclpy``
on a machine without ROS 1), ``rclpy`` imports as it is and nothing is done.
"""

from __future__ import annotations

import ctypes
import os
import sys
import sysconfig
import threading
from pathlib import Path

from spm.backend import BackendError

ROS1_NAMES = ("std_msgs", "geometry_msgs", "sensor_msgs", "rosgraph_msgs", "rospy", "genpy")
"""Top-level modules whose ROS 1 versions, once imported, keep ROS 2 out of this process."""
_lock = threading.Lock()
_active: Path | None = None


class Ros2Unavailable(BackendError):
    """ROS 2 is not installed for this Python, or this process already uses ROS 1."""


def prefix() -> Path:
    """Where ``make ros2`` installed the wheels: ``$SPM_ROS2_PREFIX``, else ``<sys.prefix>/ros2``."""
    return Path(os.environ.get("SPM_ROS2_PREFIX") or Path(sys.prefix) / "ros2")


def site_packages(root: Path) -> Path:
    return Path(sysconfig.get_path("purelib", vars={"base": str(root), "platbase": str(root)}))


def library_dirs(root: Path) -> list[Path]:
    """``<root>/lib`` and the wheels' vendored-library folders (``ros_*.libs``)."""
    return [root / "lib", *sorted(d for d in site_packages(root).glob("ros_*.libs") if d.is_dir())]


def _preload(dirs: list[Path]) -> None:
    """Load every shared library of ``dirs`` globally, retrying those whose dependencies were not
    loaded yet until a pass loads nothing more (bounded by the number of libraries)."""
    seen: set[str] = set()
    pending = []
    for path in (p for d in dirs for p in sorted(d.glob("*.so*")) if p.is_file() and not p.is_symlink()):
        if path.name not in seen:  # the wheels vendor one library under one hashed name many times:
            seen.add(path.name)  # a second copy would register its tracepoints twice (abort)
            pending.append(path)
    for _ in range(len(pending) + 1):
        failed = []
        for path in pending:
            try:
                ctypes.CDLL(str(path), mode=ctypes.RTLD_LOCAL)
            except OSError:
                failed.append(path)
        if not failed or len(failed) == len(pending):
            return
        pending = failed


def activate() -> Path | None:
    """Make ``rclpy`` and the msgs importable; returns the prefix put on the path (None: the
    environment's own). :class:`Ros2Unavailable` when it is not installed or ROS 1 is in use here."""
    global _active
    with _lock:
        if _active is not None or "rclpy" in sys.modules:
            return _active
        loaded = [n for n in ROS1_NAMES if n in sys.modules and "dist-packages" in str(getattr(sys.modules[n], "__file__", "") or "")]
        if loaded:
            raise Ros2Unavailable(f"this process already imported ROS 1 ({', '.join(loaded)}): one process uses one ROS (run ROS 2 in a process of its own)")
        root = prefix()
        if not (site_packages(root) / "rclpy").is_dir():
            try:
                import rclpy  # noqa: F401 - wheels installed into this environment itself
            except ImportError as exc:
                raise Ros2Unavailable(f"ROS 2 is not installed for this Python ({exc}; nothing at {root}): run `make ros2`") from None
            return None
        dirs = library_dirs(root)
        os.environ["LD_LIBRARY_PATH"] = os.pathsep.join([*map(str, dirs), *filter(None, os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep))])
        os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join([str(root), *filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep))])
        sys.path.insert(0, str(site_packages(root)))
        _preload(dirs)
        _active = root
        return root

