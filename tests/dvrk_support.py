"""Real ROS for the dVRK tests: a ``rosmaster`` on a free loopback port, ``spm dvrk-sim``
subprocesses and topic listeners (real rospy subscribers in a process of their own: ROS 1 allows
one master per process), all stopped by their PID (SIGTERM). Without ROS the tests skip, naming
what is missing, except under ``CI=true``, where a missing ROS fails them."""

from __future__ import annotations

import json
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
            except OSError as exc:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"rosmaster did not come up on {self.port}: {(log_dir / f'rosmaster-{self.port}.log').read_text()}") from exc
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

    def __init__(self, master: Master, *args: str, log_dir: Path, start_timeout_s: float = 60.0):
        self.master = master
        self.err_path = log_dir / f"dvrk-sim-{time.monotonic_ns()}.log"
        self.err = open(self.err_path, "w")
        env = dict(os.environ, **master.env())
        self.proc = subprocess.Popen([sys.executable, "-m", "spm.cli.main", "dvrk-sim", *args], cwd=ROOT, env=env, stdout=self.err, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + start_timeout_s  # it imports the scene twice (arm node, cameras): slow on a loaded machine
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


LISTEN_TYPES = {"pose": "geometry_msgs.msg:PoseStamped", "joints": "sensor_msgs.msg:JointState", "empty": "std_msgs.msg:Empty"}


class Listener:
    """Real rospy subscribers in a process of their own, recording every message on ``topics``
    (topic -> ``pose``, ``joints`` or ``empty``) as a JSON line: topic, header stamp (None for
    Empty) and arrival (monotonic, this machine)."""

    def __init__(self, master: Master, topics: dict[str, str], log_dir: Path):
        self.out = log_dir / f"heard-{time.monotonic_ns()}.jsonl"
        env = dict(os.environ, **master.env())
        specs = [f"{t}={kind}" for t, kind in topics.items()]
        self.proc = subprocess.Popen([sys.executable, __file__, "listen", str(self.out), *specs], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def wait_ready(self) -> Listener:
        """Block until it has subscribed (start it early: a rospy process takes about a second)."""
        line = self.proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"the listener did not start: {line}{self.proc.stdout.read() if self.proc.poll() is not None else ''}")
        return self

    def stop(self) -> list[dict]:
        """Stop it (after what is on its way arrived) and return what it heard, in arrival order."""
        time.sleep(0.2)
        _stop(self.proc)
        self.proc.stdout.close()
        return [json.loads(line) for line in self.out.read_text().splitlines()] if self.out.exists() else []


def _listen(out: str, specs: list[str]) -> None:
    """The listener process: subscribe, say ``ready``, record until SIGTERM."""
    import importlib
    import threading

    import rospy

    rospy.init_node("test_listener", anonymous=True, disable_signals=True)
    lock = threading.Lock()
    sink = open(out, "a")

    def heard(msg, topic: str) -> None:
        stamp = msg.header.stamp.to_sec() if hasattr(msg, "header") else None
        with lock:
            sink.write(json.dumps({"topic": topic, "stamp": stamp, "wall": time.monotonic()}) + "\n")
            sink.flush()

    subs = []
    for spec in specs:
        topic, kind = spec.split("=")
        module, name = LISTEN_TYPES[kind].split(":")
        subs.append(rospy.Subscriber(topic, getattr(importlib.import_module(module), name), heard, callback_args=topic, tcp_nodelay=True))
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    print("ready", flush=True)
    done.wait()
    for sub in subs:
        sub.unregister()
    sink.close()
    rospy.signal_shutdown("listener stopped")


if __name__ == "__main__" and sys.argv[1:2] == ["listen"]:
    _listen(sys.argv[2], sys.argv[3:])
