"""What ``spm run`` tells the operator: each arm's safe stop with its own reason, and a second
Ctrl-C while the report is being built that says how to build it later."""

from __future__ import annotations

import re
import subprocess
import sys

from conftest import ROOT, SETUP, TWO_ARM, events, run_spm, workflow


def test_each_arm_safe_stop_line_carries_its_own_reason(write, tmp_path):
    """psm1's move times out: its safe stop says the timeout; the retractor psm2, which did nothing
    wrong, says that the run stopped because probe aborted."""
    text = workflow(TWO_ARM, SETUP + "  backends:\n    dry-run:\n      faults: [{kind: move_timeout, arm: psm1, at_command: 2}]\n")
    out = tmp_path / "run"
    res = run_spm("run", write(text), "--out", out)
    assert res.code == 1, res.out + res.err
    lines = [line for line in res.out.splitlines() if "safe stop" in line]
    psm1 = [line for line in lines if "safe stop psm1:" in line]
    psm2 = [line for line in lines if "safe stop psm2:" in line]
    assert len(psm1) == 1 and re.search(r"safe stop psm1: timeout: move did not complete within [\d.]+ s \(injected fault\)$", psm1[0]), lines
    assert len(psm2) == 1 and re.search(r"safe stop psm2: the run stopped because probe aborted: timeout: move did not complete within [\d.]+ s \(injected fault\)$", psm2[0]), lines
    stops = {e["arm"]: e["reason"] for e in events(out) if e["type"] == "safe_stop" and not e.get("already_safe")}
    assert stops["psm1"].startswith("timeout: ") and stops["psm2"].startswith("the run stopped because probe aborted: timeout: ")


DRIVER = """
import os, signal, sys
import spm.report

real = spm.report.build_report

def interrupted(out, **kw):
    os.kill(os.getpid(), signal.SIGINT)  # the operator's second Ctrl-C, while the report is built
    return real(out, **kw)

spm.report.build_report = interrupted
from spm.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_ctrl_c_while_the_report_is_built_says_how_to_build_it_later(write, tmp_path):
    out = tmp_path / "run"
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    proc = subprocess.run([sys.executable, str(driver), "run", str(write(workflow(TWO_ARM))), "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr  # the run's outcome stands
    assert f"spm: warning: interrupted while writing the run report; the run record in {out} is complete: build the report later with `spm report {out}`" in proc.stderr
    assert "Traceback" not in proc.stderr and not (out / "report.html").exists()
    assert events(out)[-1]["type"] == "run_end"
    res = run_spm("report", out)
    assert res.code == 0, res.err
    assert (out / "report.html").is_file()
