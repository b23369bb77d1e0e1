"""Real ROS for the dVRK tests: a ``rosmaster`` on a free loopback port and ``spm dvrk-sim``
subprocesses, both stopped by their PID (SIGTERM). Without ROS the tests skip, naming what is
missing, except under ``CI=true``, where a missing ROS fails them."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def require_ros() -> None:
    """Skip (or, under CI=true, fail) unless rospy & co import and rosmaster is on PATH."""
    missing = []
    for module in ("rospy", "rosgraph", "genpy", "std_msgs.msg", "geometry_msgs.msg", "sensor_msgs.msg", "rosgraph_msgs.msg"):
        try:
            __import__(module)
        except ImportError:
            missing.append(module)
    if shutil.which("rosmaster") is None:
        missing.append("the rosmaster program")
    if missing:
        reason = f"ROS 1 is not installed ({', '.join(missing)} missing): run make ros"
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


class Master:
    """``rosmaster --core -p PORT`` on loopback."""

    def __init__(self, log_dir: Path):
        require_ros()
        self.port = free_port()
        self.uri = f"http://127.0.0.1:{self.port}"
        self.log = open(log_dir / f"rosmaster-{self.port}.log", "w")
        env = dict(os.environ, ROS_MASTER_URI=self.uri, ROS_HOSTNAME="127.0.0.1", ROS_LOG_DIR=str(log_dir))
        self.proc = subprocess.Popen(["rosmaster", "--core", "-p", str(self.port)], stdout=self.log, stderr=subprocess.STDOUT, env=env)
        deadline = time.monotonic() + 10
        while True:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    break
            except OSError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"rosmaster did not come up on {self.port}: {(log_dir / f'rosmaster-{self.port}.log').read_text()}")
                time.sleep(0.02)

    def env(self) -> dict:
        return {"ROS_MASTER_URI": self.uri, "ROS_HOSTNAME": "127.0.0.1", "ROS_LOG_DIR": str(Path(self.log.name).parent)}

    def param(self, name: str):
        import rosgraph

        try:
            return rosgraph.Master("/test", master_uri=self.uri).getParam(name)
        except Exception:  # noqa: BLE001 - not set (yet)
            return None

    def stop(self) -> None:
        _stop(self.proc)
        self.log.close()


class Sim:
    """``spm dvrk-sim ARGS`` against ``master``; ready when it has published /dvrk_sim."""

    def __init__(self, master: Master, *args: str, log_dir: Path):
        self.master = master
        self.err_path = log_dir / f"dvrk-sim-{time.monotonic_ns()}.log"
        self.err = open(self.err_path, "w")
        env = dict(os.environ, **master.env())
        self.proc = subprocess.Popen([sys.executable, "-m", "spm.cli.main", "dvrk-sim", *args], cwd=ROOT, env=env, stdout=self.err, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 30
        while master.param("/dvrk_sim") is None or master.param("/use_sim_time") is not True:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"spm dvrk-sim did not start (exit {self.proc.poll()}): {self.log()}")
            time.sleep(0.05)

    def log(self) -> str:
        if not self.err.closed:
            self.err.flush()
        return self.err_path.read_text()

    def stop(self) -> int:
        _stop(self.proc, 20.0)
        self.err.close()
        return self.proc.returncode


def run_spm(master: Master, *args, timeout: float = 300):
    """``python -m spm.cli.main ARGS`` with the master's environment."""
    from conftest import Result

    env = dict(os.environ, **master.env())
    proc = subprocess.run([sys.executable, "-m", "spm.cli.main", *map(str, args)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    return Result(proc.returncode, proc.stdout, proc.stderr)
