"""The dVRK backend over ROS 2 (rclpy, ``make ros2``) against ``spm dvrk-sim --ros 2``.

Every ROS 2 part runs in a process of its own (one process uses one ROS; this one may hold ROS 1):
the simulator, and for each case a child (tests/dvrk_ros2_cases.py) with a plain rclpy peer node
and, where the case needs it, the backend. The peer checks what is on the wire (type names,
fields, a late subscriber's latched operating state; what the backend sends); the backend runs
the busy protocol, the watchdog and a fault mid-move. Then the Calot scenario end to end with
``spm run --backend dvrk`` over ROS 2. DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE
LOCALHOST) in a domain of this test run's own. Without ROS 2 the tests skip, naming what is
missing, except under SPM_REQUIRE_ROS2=1, where they fail."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, events
from test_dvrk_scenario import short_calot

CASES = Path(__file__).with_name("dvrk_ros2_cases.py")
RATE = "5"


def require_ros2() -> None:
    """Skip (fail under SPM_REQUIRE_ROS2=1) unless make ros2's rclpy and crtk_msgs are there."""
    from spm_builtins.backends.dvrk.ros2 import env

    site = env.site_packages(env.prefix())
    missing = [name for name in ("rclpy", "crtk_msgs", "geometry_msgs", "sensor_msgs", "rosgraph_msgs") if not (site / name).is_dir()]
    if missing:
        reason = f"ROS 2 is not installed ({', '.join(missing)} missing under {site}): run make ros2"
        if os.environ.get("SPM_REQUIRE_ROS2") == "1":
            pytest.fail(reason)
        pytest.skip(reason)


def ros2_env(domain: int, log_dir: Path) -> dict:
    """This run's DDS domain, discovery on the loopback only, ROS 2 chosen, rcl's logs in ``log_dir``."""
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_VERSION="2", ROS_LOG_DIR=str(log_dir))


class Sim2:
    """``spm dvrk-sim --ros 2 ARGS``, ready when it says it is serving."""

    def __init__(self, env: dict, *args: str, log_dir: Path, start_timeout_s: float = 60.0):
        self.path = log_dir / f"dvrk-sim-ros2-{time.monotonic_ns()}.log"
        self.log_file = open(self.path, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "spm.cli.main", "dvrk-sim", "--ros", "2", "--nice", "0", "--rt-priority", "0", *args], cwd=ROOT, env=env,
            stdout=self.log_file, stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + start_timeout_s
        while "dvrk-sim: serving" not in self.log():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"spm dvrk-sim --ros 2 did not start (exit {self.proc.poll()}): {self.log()}")
            time.sleep(0.05)

    def log(self) -> str:
        if not self.log_file.closed:
            self.log_file.flush()
        return self.path.read_text()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.log_file.close()
        return self.proc.returncode


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    require_ros2()
    logs = tmp_path_factory.mktemp("ros2")
    env = ros2_env(1 + os.getpid() % 100, logs)
    s = Sim2(env, "--arms", "PSM1,PSM2", "--rate", RATE, "--disabled", log_dir=logs)
    yield env, s
    assert s.stop() == 0, s.log()


def run_case(sim, name: str, timeout_s: float = 60.0) -> dict:
    env, s = sim
    proc = subprocess.run([sys.executable, str(CASES), name], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout_s)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, f"case {name}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}\n{s.log()}"
    return json.loads(lines[-1][len("RESULT "):])


def test_message_types_fields_and_the_latched_state(sim):
    r = run_case(sim, "types")
    types = r["types"]
    assert types["/PSM1/measured_cp"] == ["geometry_msgs/msg/PoseStamped"]
    assert types["/PSM1/operating_state"] == ["crtk_msgs/msg/OperatingState"]
    assert types["/PSM1/state_command"] == ["crtk_msgs/msg/StringStamped"]
    assert types["/PSM1/jaw/measured_js"] == ["sensor_msgs/msg/JointState"]
    assert types["/PSM1/goal_reached"] == ["std_msgs/msg/Bool"]
    assert types["/clock"] == ["rosgraph_msgs/msg/Clock"]
    assert r["late_latched"] >= 1 and r["late_volatile"] == 0  # transient-local: only the late subscriber that asks for it
    assert r["late_latched"] <= 10 and r["late_states"][-1] == "DISABLED"  # the last states, the current one last
    assert r["state"] == ["DISABLED", False, False]  # the simulator started --disabled
    assert r["pose_m"] == pytest.approx([0.0, 0.0, -0.04], abs=1e-9) and r["pose_stamp_s"] > 0.0  # stamped in simulated time


def test_busy_protocol_over_ros2(sim):
    r = run_case(sim, "busy_protocol")
    assert r["first"] == ["DISABLED", False]
    assert r["homed_busy"] == [True, False]
    assert r["move_busy"] == [True, False] and r["jaw_busy"] == [True, False]
    assert 1.35 < r["elapsed_s"] < 1.41 + 1.0  # 14.1 mm at 10 mm/s, in simulated time
    assert r["error_m"] < 1e-6 and abs(r["jaw_rad"] - math.radians(40)) < 1e-6
    assert {"simulated-time", "simulator-truth"} <= set(r["capabilities"])
    assert r["peer_move_cp"] == [pytest.approx(r["goal_m"], abs=1e-9)]  # the rclpy peer heard the final move_cp
    assert r["peer_state_command"] and r["peer_state_command"][-1] == "home"  # transient-local: the last command, heard late


def test_the_watchdog_over_ros2(sim):
    r = run_case(sim, "watchdog")
    assert r["watchdog"] and re.search(r"psm2: watchdog: /PSM2/measured_cp is \d+ ms old \(limit 50 ms\)", r["watchdog"]), r
    assert "only the safe stop" in r["after"]


def test_fault_mid_move_over_ros2(sim):
    r = run_case(sim, "fault_mid_move")
    assert r["fault"] and re.search(r"went to FAULT during the move_cp|reported an error during the move_cp: PSM1: simulated fault", r["fault"]), r
    assert r["at_inject_m"] >= 0.01
    assert r["at_inject_m"] <= r["moved_m"] < 0.035  # stopped part-way along the 40 mm, soon after the fault
    assert r["state"] == "FAULT"


def test_calot_scenario_over_ros2(tmp_path):
    require_ros2()
    env = ros2_env(1 + (os.getpid() + 50) % 100, tmp_path)
    wf = short_calot(tmp_path)
    truth = tmp_path / "truth.json"
    s = Sim2(env, "--scene", wf, "--rate", RATE, "--truth-out", str(truth), log_dir=tmp_path)
    out = tmp_path / "run"
    try:
        proc = subprocess.run([sys.executable, "-m", "spm.cli.main", "run", wf, "--backend", "dvrk", "--out", str(out), "--yes"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    finally:
        code = s.stop()
    assert code == 0, s.log()
    assert proc.returncode == 0, proc.stdout + proc.stderr + s.log()
    summary = json.loads((out / "summary.json").read_text())
    robot = {t["id"]: t for t in summary["subtasks"] if t["type"] != "surgeon"}
    assert robot["retract_gallbladder"]["status"] == "succeeded" and robot["dissect_calot_triangle"]["status"] == "succeeded"
    ev = events(out)
    backend = next(e for e in ev if e["type"] == "backend")
    assert {"simulated-time", "simulator-truth"} <= set(backend["capabilities"])
    captures = [e for e in ev if e["type"] == "capture"]
    assert captures and all(c["shape"] == [480, 640, 3] for c in captures)  # images over ROS 2
    doc = json.loads(truth.read_text())
    assert len([d for d in doc["dissections"] if d["arm"] == "psm1"]) >= robot["dissect_calot_triangle"]["iterations"] >= 1
    assert doc["arms"]["psm2"]["move_commands"] > 0
