"""spm sweep --ray on a real local Ray cluster (loopback only, two CPUs, a token of its own in a
temporary folder), started with ``ray start --head`` and stopped with ``ray stop``; a worker
killed mid-sample: Ray reruns the task and the sample is recorded once."""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from conftest import ROOT
from sweep_support import attempts, first_started, table_rows, wait_for, write_spec

if os.environ.get("CI") != "true":
    pytest.importorskip("ray")
RAY = str(Path(sys.executable).with_name("ray"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_cluster():
    """A head node on 127.0.0.1 with 2 CPUs; yields (address, env for its clients); ``ray stop`` at the end."""
    folder = Path(tempfile.mkdtemp(prefix="spmray"))  # short: Ray's socket paths must fit in 107 bytes
    token = folder / "auth_token"
    token.write_text(secrets.token_hex(32))
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
    # RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0: Ray's node address stays the loopback one (otherwise it
    # replaces 127.0.0.1 by the machine's outward address)
    port = _free_port()
    start = [RAY, "start", "--head", "--port", str(port), "--num-cpus", "2", "--node-ip-address", "127.0.0.1", "--include-dashboard=false", "--disable-usage-stats", "--temp-dir", str(folder / "ray")]
    started = subprocess.run(start, env=env, capture_output=True, text=True, timeout=180)

    def stop() -> None:
        subprocess.run([RAY, "stop", "--force"], env=env, capture_output=True, text=True, timeout=120)
        shutil.rmtree(folder, ignore_errors=True)

    if started.returncode != 0:
        stop()
        pytest.fail(f"ray start failed: {started.stderr[-2000:]}")
    try:
        yield f"127.0.0.1:{port}", env
    finally:
        stop()


def test_a_sweep_on_ray_survives_a_killed_worker(tmp_path, ray_cluster):
    address, env = ray_cluster
    spec = write_spec(tmp_path, samples=3, iterations=2)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "spm.cli.main", "sweep", str(spec), "-o", str(out), "--ray", address], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sample, pid = wait_for(lambda: first_started(out), 120, "a sample to start on a Ray worker")
        wait_for(lambda: (out / "runs" / sample / "events.jsonl").is_file(), 60, "the sample's run to start")
        os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert "Ray cluster at 127.0.0.1" in stdout and "2 CPUs" in stdout
    rows = table_rows(out)
    assert len(rows) == 3 and len({r["sample_id"] for r in rows}) == 3
    tries = attempts(out, sample)
    assert len(tries) == 2 and tries[0]["pid"] == pid and tries[1]["pid"] != pid
    killed = next(r for r in rows if r["sample_id"] == sample)
    assert killed["attempts"] == 2 and killed["status"] != "crashed" and (out / killed["run_dir"] / "summary.json").is_file()
    assert all(r["attempts"] == 1 for r in rows if r["sample_id"] != sample)


def test_a_cluster_that_does_not_answer_is_exit_2(tmp_path):
    spec = write_spec(tmp_path, samples=1)
    port = _free_port()
    r = subprocess.run([sys.executable, "-m", "spm.cli.main", "sweep", str(spec), "-o", str(tmp_path / "out"), "--ray", f"127.0.0.1:{port}"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert f"--ray 127.0.0.1:{port}: nothing answers there" in r.stderr and "ray start --head" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()
