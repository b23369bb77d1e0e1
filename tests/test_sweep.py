"""spm sweep: small real sweeps of dry-run samples through the CLI in a subprocess (a process
pool of real workers), the SPEC's bad inputs, resuming, a worker killed mid-sample, Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
from conftest import ROOT, run_spm
from sweep_support import attempts, first_started, table_rows, wait_for, write_spec

from spm.cli.main import main
from spm.hookspecs import hookimpl
from spm.model.workflow import StrictModel
from spm.plugins import build_registry, new_plugin_manager
from spm.plugins.registry import RegistryError
from spm.sweep.functions import SweepFunction
from spm.sweep.page import wilson_interval
from spm.sweep.sampling import draw
from spm.sweep.spec import load_spec

pytest.importorskip("pyarrow")


# ----------------------------------------------------------------------------- whole sweeps


def test_a_sweep_resumes_and_records_every_sample_once(tmp_path):
    spec = write_spec(tmp_path, samples=3)
    out = tmp_path / "out"
    first = run_spm("sweep", spec, "-o", out, "--workers", "2", "--limit", "1", timeout=240)
    assert first.code == 0, first.err
    assert "/1 succeeded" in first.out and "1 run now" in first.out
    assert len(table_rows(out)) == 1
    second = run_spm("sweep", spec, "-o", out, "--workers", "2", timeout=240)
    assert second.code == 0, second.err
    assert "1 of 3 samples already in" in second.err
    assert "2 run now" in second.out and "1 already done" in second.out
    rows = table_rows(out)
    ids = [r["sample_id"] for r in rows]
    assert len(ids) == 3 and len(set(ids)) == 3
    assert ids == [s.id for s in draw(load_spec(spec))]
    for r in rows:
        assert len(attempts(out, r["sample_id"])) == 1 and r["attempts"] == 1
        run = out / r["run_dir"]
        assert (run / "events.jsonl").is_file() and (run / "summary.json").is_file() and (run / "report.html").is_file()
        assert json.loads((run / "summary.json").read_text())["status"] == r["status"]
        assert r["status"] in ("succeeded", "aborted", "refused", "failed") and r["iterations"] >= 1
        assert r["texture"] in ("tissue", "kraft") and 0 <= r["rotation_deg"] < 40
        assert isinstance(r["line_mm"], list) and r["dissections"] == len(r["line_mm"]) >= 1  # phantom_truth
        assert r["seed"] == json.loads((run / "sample.json").read_text())["seed"]
    # the progress: one line per finished sample when stderr is not a terminal
    assert "[2/3]" in second.err and "[3/3]" in second.err and "ETA" in second.err
    csv = (out / "results.csv").read_text().splitlines()
    assert len(csv) == 4 and csv[0].startswith('"sample_id"')
    page = (out / "sweep.html").read_text()
    assert "Success rate per factor" in page and page.count("<img") >= 5 and "95 % Wilson" in page
    assert f'href="runs/{ids[0]}/report.html"' in page or any(f'href="runs/{i}/report.html"' in page for i in ids)
    os.remove(out / "sweep.html")
    again = run_spm("sweep", "--report", out)
    assert again.code == 0 and (out / "sweep.html").is_file()


def test_a_pool_worker_killed_mid_sample_is_rerun_and_recorded_once(tmp_path):
    spec = write_spec(tmp_path, samples=1, iterations=2)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "spm.cli.main", "sweep", str(spec), "-o", str(out), "--workers", "1"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sample, pid = wait_for(lambda: first_started(out), 90, "a sample to start")
        wait_for(lambda: (out / "runs" / sample / "events.jsonl").is_file(), 60, "the sample's run to start")
        os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    rows = table_rows(out)
    assert [r["sample_id"] for r in rows] == [sample]
    killed = next(r for r in rows if r["sample_id"] == sample)
    tries = attempts(out, sample)
    assert len(tries) == 2 and tries[0]["pid"] == pid and tries[1]["pid"] != pid
    assert killed["attempts"] == 2 and killed["status"] != "crashed"


def test_ctrl_c_stops_the_sweep_and_the_next_run_finishes_it(tmp_path):
    spec = write_spec(tmp_path, samples=2)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "spm.cli.main", "sweep", str(spec), "-o", str(out), "--workers", "1"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: list((out / "table").glob("*.parquet")) if (out / "table").is_dir() else None, 120, "the first result")
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted" in stdout and "run the same command again to resume" in stdout
    kept = table_rows(out)
    assert len(kept) == 1
    again = run_spm("sweep", spec, "-o", out, "--workers", "1", timeout=240)
    assert again.code == 0, again.err
    rows = table_rows(out)
    assert len(rows) == 2 and len({r["sample_id"] for r in rows}) == 2
    assert {r["sample_id"]: r["finished_at"] for r in kept}.items() <= {r["sample_id"]: r["finished_at"] for r in rows}.items()


# ----------------------------------------------------------------------------- bad input


def _spec_with(tmp_path, old: str, new: str):
    path = write_spec(tmp_path)
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return path, text[: text.index(old)].count("\n") + 1


def spm_in_process(capsys, *args) -> tuple[int, str]:
    """The real CLI in this process (no interpreter start-up): exit code and stderr."""
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            "path: setup.scene.phantom.rotation_deg, uniform", "path: setup.scene.phantm.rotation_deg, uniform",
            "vary.rotation_deg.path: setup.scene.phantm.rotation_deg: unknown field 'phantm' (did you mean 'phantom'?)",
        ),
        ("uniform: [0, 40], stratified: true", "uniform: [40, 0], stratified: true", "low 40"),
        ("cycle: [tissue, kraft]", "cycle: [tissue, kraft], uniform: [0, 1]", "give exactly one of"),
        ("fn: around,", "fn: arround,", "unknown derive function 'arround' (did you mean 'around'?)"),
        ("fn: phantom_truth,", "fn: line_clicks,", "'line_clicks' is a derive function, not a measure one"),
        ("noise_px: $click_noise_px", "noise_px: $click_nois_px", "$click_nois_px is not a factor of vary"),
        ("below: 60", "below: -60", "derive[1].with.below"),
        ("  texture: {path", "  Texture: {path", "factor name 'Texture' must match"),
        ("  click_noise_px: {", "  status: {", "factor name 'status' is a column every sample has"),
        ("samples: 4", "samples: 0", "samples"),
        ("subtasks.dissect_calot_triangle.params.max_iterations", "subtasks.dissect_calot.params.max_iterations", "no subtask 'dissect_calot'"),
    ],
)
def test_a_bad_spec_is_exit_2_at_its_line(tmp_path, capsys, old, new, message):
    path, line = _spec_with(tmp_path, old, new)
    code, err = spm_in_process(capsys, "sweep", path, "-o", tmp_path / "out")
    assert code == 2, err
    assert message in err, err
    assert f"{path}:{line}:" in err, err
    assert "Traceback" not in err and "nothing was run" in err
    assert not (tmp_path / "out").exists()


def test_a_missing_workflow_is_named(tmp_path, capsys):
    path = write_spec(tmp_path)
    path.write_text(path.read_text().replace(str(ROOT / "workflows" / "cholecystectomy.yaml"), "nowhere/wf.yaml"))
    code, err = spm_in_process(capsys, "sweep", path, "-o", tmp_path / "out")
    assert code == 2 and f"{path}:2:" in err and "no such file: nowhere/wf.yaml" in err


def test_an_invalid_first_variant_runs_nothing(tmp_path, capsys):
    path = write_spec(tmp_path)
    iterations = "  subtasks.dissect_calot_triangle.params.max_iterations: 1"
    path.write_text(path.read_text().replace(iterations, "  subtasks.dissect_calot_triangle.params.jaw_open_deg: 500\n" + iterations))
    code, err = spm_in_process(capsys, "sweep", path, "-o", tmp_path / "out")
    assert code == 2, err
    assert "the first sample's workflow" in err and "jaw_open_deg" in err and "nothing was run" in err
    assert not (tmp_path / "out").exists()


def test_a_folder_of_another_sweep_is_refused(tmp_path, capsys):
    spec = write_spec(tmp_path, samples=1)
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"key": "0123456789abcdef", "spec": "/elsewhere/other.yaml"}))
    code, err = spm_in_process(capsys, "sweep", spec, "-o", out)
    assert code == 2 and "holds the results of another sweep" in err and "/elsewhere/other.yaml" in err
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    code, err = spm_in_process(capsys, "sweep", spec, "-o", tmp_path / "other")
    assert code == 2 and "already holds files that are not a sweep's" in err


@pytest.mark.parametrize(
    "args, message",
    [
        (["--report", "{tmp}"], "not a sweep folder (no sweep.json"),
        (["{spec}"], "spm sweep SPEC -o DIR"),
        (["{spec}", "-o", "{tmp}/o", "--workers", "0"], "--workers 0: must be at least 1"),
        (["{spec}", "-o", "{tmp}/o", "--ray", "--workers", "2"], "--workers is for the local pool"),
    ],
)
def test_bad_command_lines(tmp_path, capsys, args, message):
    spec = write_spec(tmp_path)
    code, err = spm_in_process(capsys, "sweep", *[a.format(tmp=tmp_path, spec=spec) for a in args])
    assert code == 2 and message in err and "Traceback" not in err


# ----------------------------------------------------------------------------- draws, ids, Wilson


def test_sample_ids_follow_the_spec_and_its_seed(tmp_path):
    a = [s.id for s in draw(load_spec(write_spec(tmp_path, seed=3, name="a.yaml")))]
    b = [s.id for s in draw(load_spec(write_spec(tmp_path, seed=3, name="b.yaml")))]
    c = [s.id for s in draw(load_spec(write_spec(tmp_path, seed=4, name="c.yaml")))]
    assert a == b and a != c and len(set(a)) == 4
    assert a[:2] == [s.id for s in draw(load_spec(write_spec(tmp_path, seed=3, name="d.yaml")))][:2]
    assert load_spec(tmp_path / "a.yaml").key == load_spec(tmp_path / "b.yaml").key != load_spec(tmp_path / "c.yaml").key


def test_kinds_of_factors(tmp_path):
    path = tmp_path / "kinds.yaml"
    path.write_text(f"""sweep: 1
workflow: {ROOT / 'workflows' / 'cholecystectomy.yaml'}
seed: 1
samples: 10
vary:
  arm_speed: {{path: subtasks.dissect_calot_triangle.params.speed_mm_s, grid: [10, 20]}}
  rot: {{path: setup.scene.phantom.rotation_deg, uniform: [0, 50], stratified: true}}
  jaw: {{path: subtasks.dissect_calot_triangle.params.jaw_open_deg, normal: [45, 2], stratified: true, clip: [40, 50], round: 2}}
  noise: {{path: setup.backends.dry-run.tracking_noise_mm, log_uniform: [0.01, 1.0]}}
  tex: {{path: setup.scene.phantom.texture, choice: [tissue, kraft], stratified: true}}
  seed: {{integers: [1, 5]}}
""")
    samples = draw(load_spec(path))
    assert len(samples) == 20
    assert [s.values["arm_speed"] for s in samples] == [10] * 10 + [20] * 10
    strata = sorted(int(s.values["rot"] // 5) for s in samples[:20])
    assert sorted(set(strata)) == list(range(10))  # 20 draws over 10 strata of width 5: every one used
    assert all(40 <= s.values["jaw"] <= 50 and round(s.values["jaw"], 2) == s.values["jaw"] for s in samples)
    assert all(0.01 <= s.values["noise"] < 1.0 for s in samples)
    assert sorted(s.values["tex"] for s in samples).count("tissue") == 10
    assert all(s.seed == s.values["seed"] and 1 <= s.seed < 5 for s in samples)


def test_wilson_interval():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and abs(hi - 0.2775) < 1e-3  # Brown, Cai & DasGupta (2001): 0 of 10
    lo, hi = wilson_interval(8, 10)
    assert abs(lo - 0.4902) < 1e-3 and abs(hi - 0.9433) < 1e-3


# ----------------------------------------------------------------------------- the hook


class NoiseParams(StrictModel):
    path: str
    value: float


class SetNumber(SweepFunction):
    name = "set_number"
    summary = "set a number"
    Params = NoiseParams

    def derive(self, doc, params):
        return {params.path: params.value}


class MyPlugin:
    @hookimpl
    def spm_register_sweep_functions(self, register):
        register(SetNumber())


class Clash:
    @hookimpl
    def spm_register_sweep_functions(self, register):
        register(SetNumber())


def test_plugins_register_sweep_functions():
    pm = new_plugin_manager(load_entry_points=False)
    pm.register(MyPlugin(), name="mine")
    registry = build_registry(pm)
    assert registry.get("sweep_function", "set_number").role == "derive"
    assert {"shift", "around", "line_clicks", "phantom_truth"} <= set(registry.names("sweep_function"))
    assert registry.by_plugin("mine") == {"sweep_function": ["set_number"]}
    pm.register(Clash(), name="other")
    with pytest.raises(RegistryError, match="sweep_function 'set_number' is registered twice"):
        build_registry(pm)


def test_a_bad_replay_spec_is_exit_2_at_its_line(tmp_path, capsys):
    spec = tmp_path / "replay.yaml"
    spec.write_text("sweep: 1\nreplay: nowhere/*\nvary:\n  g: {path: profile.target_in_group, grid: [centre]}\n")
    code, err = spm_in_process(capsys, "sweep", spec, "-o", tmp_path / "out")
    assert code == 2 and f"{spec}:2:" in err and "'nowhere/*' names no run record folder" in err
    spec.write_text(f"sweep: 1\nreplay: nowhere/*\nworkflow: {ROOT / 'workflows' / 'cholecystectomy.yaml'}\n")
    code, err = spm_in_process(capsys, "sweep", spec, "-o", tmp_path / "out")
    assert code == 2 and f"{spec}:1:" in err and "give either workflow (a workflow to run) or replay" in err


def test_a_process_given_one_cpu_encodes_its_pngs_on_one_thread():
    """A sweep sample runs with ``cv2.setNumThreads(1)`` (the one CPU its pool slot or Ray task
    reserved): the two PNGs of a stereo pair are then encoded one after the other, not at once."""
    import cv2

    from spm.run.execution import _png_threads

    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(1)
        assert _png_threads() == 1
        cv2.setNumThreads(2)
        assert _png_threads() == 2
    finally:
        cv2.setNumThreads(before)
