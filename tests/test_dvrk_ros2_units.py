"""ROS 2 pieces that need no ROS: which transport the options select, bad input, and what a
machine without ``make ros2`` says (no traceback)."""

from __future__ import annotations

import re

import pytest
from conftest import SEQUENCE, SETUP, run_spm, workflow

BODY = SEQUENCE.format(primitives="          - move_to: {position_mm: [0, 0, -110], speed_mm_s: 10}")


def dvrk_workflow(tmp_path, options: str) -> str:
    setup = SETUP.replace("backend: dry-run", "backend: dvrk") + f"  backends:\n    dvrk: {{{options}}}\n"
    path = tmp_path / "wf.yaml"
    path.write_text(workflow(BODY, setup))
    return str(path)


@pytest.mark.parametrize(
    ("options", "ros_version", "expected"),
    [
        ({}, None, "ros1"),
        ({}, "1", "ros1"),
        ({}, "2", "ros2"),
        ({"ros": 2}, None, "ros2"),
        ({"ros": 1}, "2", "ros1"),  # the workflow's word wins over the environment
        ({"ros": 2, "transport": "ros1"}, "2", "ros1"),  # a transport by name wins over both
    ],
)
def test_ros_selects_the_transport(monkeypatch, options, ros_version, expected):
    from spm_builtins.backends.dvrk.options import DvrkOptions

    if ros_version is None:
        monkeypatch.delenv("ROS_VERSION", raising=False)
    else:
        monkeypatch.setenv("ROS_VERSION", ros_version)
    assert DvrkOptions(**options).transport_name() == expected


def test_an_unknown_ros_is_a_clear_error(tmp_path):
    wf = dvrk_workflow(tmp_path, "ros: 3")
    res = run_spm("validate", wf)
    assert res.code == 2
    text = res.out + res.err
    assert "Traceback" not in text
    assert re.search(r"wf\.yaml:\d+:\d+: error: setup\.backends\.dvrk\.ros: Input should be 1 or 2, got 3", text), text


def test_without_ros2_the_simulator_says_how_to_install_it(tmp_path):
    res = run_spm("dvrk-sim", "--ros", "2", "--duration-s", "1", env={"SPM_ROS2_PREFIX": str(tmp_path / "none")})
    assert res.code == 2, res.out + res.err
    assert "Traceback" not in res.err
    assert "ROS 2 is not installed for this Python" in res.err and "make ros2" in res.err


def test_without_ros2_a_run_says_how_to_install_it(tmp_path):
    wf = dvrk_workflow(tmp_path, "ros: 2, connect_timeout_s: 1")
    res = run_spm("run", wf, "--backend", "dvrk", "--yes", "--out", str(tmp_path / "run"), env={"SPM_ROS2_PREFIX": str(tmp_path / "none")})
    assert res.code != 0
    assert "Traceback" not in res.err
    assert "ROS 2 is not installed for this Python" in res.out + res.err and "make ros2" in res.out + res.err


def test_a_process_that_uses_ros1_refuses_ros2():
    import subprocess
    import sys

    probe = "import std_msgs.msg, sys; sys.exit(0 if 'dist-packages' in std_msgs.__file__ else 3)"
    if subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode != 0:
        pytest.skip("ROS 1 (Debian's std_msgs) is not installed: make ros")
    code = (
        "import std_msgs.msg\n"
        "from spm_builtins.backends.dvrk.ros2.env import Ros2Unavailable, activate\n"
        "try:\n    activate()\nexcept Ros2Unavailable as exc:\n    print(exc)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "this process already imported ROS 1 (std_msgs" in proc.stdout, proc.stdout + proc.stderr
