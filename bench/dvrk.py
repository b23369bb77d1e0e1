"""Latency of the dVRK backend over loopback ROS 1, against a bare rospy PoseStamped round trip.

What it measures
    A ``rosmaster`` on a free loopback port and ``spm dvrk-sim --arms PSM1`` (real time) are started;
    the dVRK backend connects in this process. Measured in the same run:

    - ``baseline_round_trip_ms``: a bare rospy PoseStamped sent to an echo node (another process)
      and received back (TCP_NODELAY both ways): the floor of any command/feedback loop;
    - ``command_to_motion_ms``: from ``move_cp()`` to the first ``measured_cp`` that shows the tip
      moving (a 2 mm move at 20 mm/s, from rest): the backend's first setpoint, the simulator's next
      100 Hz tick, the state coming back;
    - ``move_overhead_ms``: ``Motion.wait`` minus the move's nominal duration (the final
      ``move_cp`` and its busy protocol, the goal check);
    - ``state_period_ms``: the intervals between ``measured_cp`` arrivals in the backend (nominal
      10 ms), and ``state_jitter_ms`` their deviation from 10 ms.
    Reported: median, p95, max (ms).

How to run
    make ros && .venv/bin/python bench/dvrk.py [--moves 30] [--pings 300] [--state-s 5] [--json-only]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ECHO = """
import rospy
from geometry_msgs.msg import PoseStamped
rospy.init_node('bench_echo', disable_signals=True)
pub = rospy.Publisher('/bench/pong', PoseStamped, queue_size=10, tcp_nodelay=True)
rospy.Subscriber('/bench/ping', PoseStamped, pub.publish, tcp_nodelay=True)
rospy.spin()
"""


def stats(values_ms) -> dict:
    v = np.asarray(values_ms, float)
    return {"n": int(v.size), "median": round(float(np.median(v)), 3), "p95": round(float(np.percentile(v, 95)), 3), "max": round(float(v.max()), 3)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.01)


def baseline(pings: int) -> list[float]:
    import rospy
    from geometry_msgs.msg import PoseStamped

    got = {}
    done = threading.Event()

    def pong(msg):
        got[msg.pose.position.x] = time.perf_counter()
        done.set()

    pub = rospy.Publisher("/bench/ping", PoseStamped, queue_size=10, tcp_nodelay=True)
    sub = rospy.Subscriber("/bench/pong", PoseStamped, pong, tcp_nodelay=True)
    wait_for(lambda: pub.get_num_connections() > 0 and sub.get_num_connections() > 0, 10, "the echo node")
    rtts = []
    for i in range(pings + 20):
        done.clear()
        msg = PoseStamped()
        msg.pose.position.x = float(i)
        t0 = time.perf_counter()
        pub.publish(msg)
        if not done.wait(1.0):
            raise RuntimeError("echo lost a message")
        if i >= 20:  # warm-up
            rtts.append((got[float(i)] - t0) * 1000)
        time.sleep(0.002)
    pub.unregister()
    sub.unregister()
    return rtts


def backend_latency(moves: int, state_s: float) -> dict:
    from spm.geometry import Pose
    from spm.model.workflow import SetupSpec
    from spm_builtins.backends.dvrk.backend import DvrkBackend
    from spm_builtins.backends.dvrk.options import DvrkOptions

    b = DvrkBackend(SetupSpec.model_validate({"arms": {"psm1": {}}}), DvrkOptions(watchdog_max_age_s=0.5))
    b.start()
    arm = b.arms["psm1"]
    feed = arm.feed
    to_motion, overhead = [], []
    try:
        home = arm.measured_cp().pose
        for i in range(moves):
            start = arm.measured_cp().pose
            goal = Pose.from_position(home.position + np.array([0.002 if i % 2 == 0 else 0.0, 0.0, 0.0]))
            t0 = time.perf_counter()
            motion = arm.move_cp(goal, 0.02)
            first = feed.wait(lambda start=start: feed.measured_cp if feed.measured_cp.value.distance_to(start) > 5e-5 else None, 2.0)
            t1 = time.perf_counter()
            if first is None:
                raise RuntimeError("the arm did not move")
            motion.wait(5.0)
            t2 = time.perf_counter()
            to_motion.append((t1 - t0) * 1000)
            overhead.append((t2 - t0) * 1000 - start.distance_to(goal) / 0.02 * 1000)
            time.sleep(0.05)
        arrivals = []
        last = [None]

        def watch():
            t_end = time.monotonic() + state_s
            while time.monotonic() < t_end:
                m = feed.wait(lambda: feed.measured_cp if feed.measured_cp is not last[0] else None, 1.0)
                if m is not None:
                    last[0] = m
                    arrivals.append(m.wall_s)

        watch()
    finally:
        b.stop()
    periods = np.diff(arrivals) * 1000
    return {"command_to_motion_ms": stats(to_motion), "move_overhead_ms": stats(overhead), "state_period_ms": stats(periods), "state_jitter_ms": stats(np.abs(periods - 10.0))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--moves", type=int, default=30)
    ap.add_argument("--pings", type=int, default=300)
    ap.add_argument("--state-s", type=float, default=5.0)
    ap.add_argument("--json-only", action="store_true")
    args = ap.parse_args()
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    env = dict(os.environ, ROS_MASTER_URI=uri, ROS_HOSTNAME="127.0.0.1")
    os.environ.update(ROS_MASTER_URI=uri, ROS_HOSTNAME="127.0.0.1")
    procs = [subprocess.Popen(["rosmaster", "--core", "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)]
    try:
        wait_for(lambda: subprocess.run(["true"]).returncode == 0 and _connects(port), 10, "rosmaster")
        procs.append(subprocess.Popen([sys.executable, "-m", "spm.cli.main", "dvrk-sim", "--arms", "PSM1"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        procs.append(subprocess.Popen([sys.executable, "-c", ECHO], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        import rosgraph

        from spm_builtins.backends.dvrk.ros1.node import ensure_node

        wait_for(lambda: _has_param(rosgraph, uri, "/dvrk_sim"), 30, "spm dvrk-sim")
        ensure_node("bench_dvrk")
        summary = {"baseline_round_trip_ms": stats(baseline(args.pings))}
        summary.update(backend_latency(args.moves, args.state_s))
        summary["command_to_motion_over_baseline"] = round(summary["command_to_motion_ms"]["median"] / summary["baseline_round_trip_ms"]["median"], 1)
        summary["load_average_1min"] = round(os.getloadavg()[0], 2)
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    if not args.json_only:
        err = sys.stderr
        err.write(f"dVRK backend over loopback ROS 1 (load average {summary['load_average_1min']})\n")
        err.write(f"{'measure':<26}{'n':>6}{'median ms':>11}{'p95 ms':>9}{'max ms':>9}\n" + "-" * 61 + "\n")
        for k in ("baseline_round_trip_ms", "command_to_motion_ms", "move_overhead_ms", "state_period_ms", "state_jitter_ms"):
            v = summary[k]
            err.write(f"{k[:-3]:<26}{v['n']:>6}{v['median']:>11.3f}{v['p95']:>9.3f}{v['max']:>9.3f}\n")
        err.write(f"\ncommand to motion / bare round trip: {summary['command_to_motion_over_baseline']:.1f}x\n")
    print(json.dumps(summary, indent=2))
    return 0


def _connects(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def _has_param(rosgraph, uri: str, name: str) -> bool:
    try:
        rosgraph.Master("/bench", master_uri=uri).getParam(name)
        return True
    except Exception:  # noqa: BLE001 - not set, or no master to ask: not there
        return False


if __name__ == "__main__":
    sys.exit(main())
