"""The Calot-triangle scenario over ROS while two busy processes compete for the cores (issue 14).

``spm run workflows/cholecystectomy.yaml --backend dvrk`` against ``spm dvrk-sim --scene`` failed
with the 50 ms watchdog whenever other work kept the cores busy. Measured (stamp at publish in the
simulator, arrival in the backend's callback, thread CPU and run-queue time, garbage collections):
the simulator's state was late far more often than the backend read it late. Its tick, 2-5 ms of
CPU, took 30-225 ms of wall time: it waited for the ROS receive threads' lock and for the
interpreter lock behind one rospy writer thread per subscriber, waited for a core at nice -10, and
stopped for 70-160 ms full garbage collections. :mod:`spm_builtins.backends.dvrk.sim.node` now does all its work
in the tick (queued commands, synchronous publishing), freezes its long-lived objects out of the
collector, and runs at a real-time priority as the dVRK console does.

Here the scenario runs with the workflow's own safety margins, the 50 ms watchdog among them,
against the real simulator over a real ROS master, while two ``while True: pass`` processes keep
both cores busy. Shortened as in test_dvrk_scenario.py (a shallower exposure target, at most 4
iterations) and at 5x real time to stay within the CI's time. Besides the run's success, the
simulator's own record of the wall time between its ticks (``tick_gaps`` in its truth file) must
never exceed the watchdog's 50 ms: the publisher's side of a stale state, measured where it starts.
With the simulator as it was, on this two-core machine with other work running, the same test
failed twice out of two (``/PSM1/measured_cp is 65 ms old``; ticks up to 70 ms apart, 4 over
50 ms); now the longest gap was 12 ms.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import ROOT, events
from dvrk_support import Master, Sim, require_ros, run_spm

RATE = "5"
BUSY_PROCESSES = 2
RUN_TIMEOUT_S = 150.0


def calot_with_the_real_margins(tmp_path) -> str:
    """workflows/cholecystectomy.yaml shortened (2.5 mm / 5 % exposure target, at most 4
    iterations) with its dVRK options untouched: the 50 ms watchdog and nice -10."""
    text = (ROOT / "workflows/cholecystectomy.yaml").read_text()
    assert "watchdog_max_age_s: 0.05" in text and "nice: -10" in text
    text = text.replace("target_depth_mm: 5 ", "target_depth_mm: 2.5 ").replace("exposed_fraction: 0.85", "exposed_fraction: 0.05").replace("max_iterations: 80", "max_iterations: 4")
    assert "max_iterations: 4" in text and "exposed_fraction: 0.05" in text
    (tmp_path / "lib").mkdir(exist_ok=True)
    (tmp_path / "lib/calot.yaml").write_text((ROOT / "workflows/lib/calot.yaml").read_text())
    path = tmp_path / "calot.yaml"
    path.write_text(text)
    return str(path)


class BusyCores:
    """Processes spinning at the ordinary priority (``start``), killed by their PID at teardown."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, count: int = BUSY_PROCESSES) -> None:
        for _ in range(count):
            self.procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))

    def all_running(self) -> bool:
        return bool(self.procs) and all(p.poll() is None for p in self.procs)

    def kill(self) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait(10)


@pytest.fixture
def busy_cores():
    busy = BusyCores()
    try:
        yield busy
    finally:
        busy.kill()


@pytest.fixture
def master(tmp_path):
    require_ros()
    m = Master(tmp_path)
    yield m
    m.stop()


def test_calot_scenario_with_two_busy_processes(master, busy_cores, tmp_path):
    wf = calot_with_the_real_margins(tmp_path)
    truth = tmp_path / "truth.json"
    sim = Sim(master, "--scene", wf, "--rate", RATE, "--truth-out", str(truth), log_dir=tmp_path)  # its start-up is not what is measured
    try:
        busy_cores.start()
        out = tmp_path / "run"
        res = run_spm(master, "run", wf, "--backend", "dvrk", "--yes", "--out", out, timeout=RUN_TIMEOUT_S)
        assert busy_cores.all_running()  # they competed to the end
    finally:
        code = sim.stop()
    log = sim.log()
    assert code == 0, log
    assert "warning" not in log, log  # the real-time priority and nice were granted
    assert res.code == 0, res.out + res.err + log
    summary = json.loads((out / "summary.json").read_text())
    robot = {s["id"]: s for s in summary["subtasks"] if s["type"] != "surgeon"}
    assert robot["retract_gallbladder"]["status"] == "succeeded"
    assert robot["dissect_calot_triangle"]["status"] == "succeeded" and robot["dissect_calot_triangle"]["iterations"] >= 1
    ev = events(out)
    assert not [e for e in ev if "watchdog" in json.dumps(e)]
    assert {c["arm"] for c in ev if c["type"] == "command"} == {"psm1", "psm2"}
    gaps = json.loads(truth.read_text())["tick_gaps"]
    assert gaps["over"] == 0, gaps  # the publisher's side: no state went out later than the watchdog's limit
