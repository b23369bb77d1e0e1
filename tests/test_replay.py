"""spm replay: a recorded dry-run blunt dissection re-run from its kept stereo pairs reproduces
every decision; new params change them; bad inputs are exit 2 naming the problem; the pairs are
kept as setup.record.images says."""

from __future__ import annotations

import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import yaml
from conftest import ROOT, run_spm

from spm.backend import StereoFrame
from spm.cli.main import main
from spm.run.execution import RunContext
from spm.run.record import RunRecorder
from spm_builtins.backends.phantom_sweep import true_line_px


def small_workflow(folder, iterations: int = 2):
    """The Calot workflow on 320 x 240 images, clicks on the phantom's true line, a few iterations."""
    doc = yaml.safe_load((ROOT / "workflows" / "cholecystectomy.yaml").read_text())
    cam = doc["setup"]["cameras"]["stereo"]
    cam.update(image_size_px=[320, 240], focal_px=600)
    sub = next(s for ph in doc["procedure"]["phases"] for s in ph["subtasks"] if s.get("id") == "dissect_calot_triangle")
    start, end = true_line_px(doc["setup"]["scene"]["phantom"], cam)
    sub["params"].update(max_iterations=iterations, line={"start_px": np.round(start).tolist(), "end_px": np.round(end).tolist()})
    phase = next(ph for ph in doc["procedure"]["phases"] if any(s.get("id") == "dissect_calot_triangle" for s in ph["subtasks"]))
    for item in phase["subtasks"]:
        if "use" in item:
            item["use"] = str(ROOT / "workflows" / item["use"].partition("#")[0]) + "#" + item["use"].partition("#")[2]
    path = folder / "wf.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("replay")
    wf = small_workflow(folder)
    run = folder / "run"
    r = run_spm("run", wf, "--out", run, "--seed", "5", "-q", timeout=240)
    assert r.code in (0, 1), r.err
    return run


def perception_events(run):
    return [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines() if '"perception"' in line and json.loads(line)["type"] == "perception"]


def test_replay_with_the_recorded_params_reproduces_every_decision(recorded, tmp_path):
    events = perception_events(recorded)
    assert len(events) >= 2 and all(e["stereo_pair"] for e in events)
    r = run_spm("replay", recorded, "-o", tmp_path / "rp", "--json")
    assert r.code == 0, r.err
    doc = r.json()
    assert doc["decisions"] == len(events) and doc["changed"] == 0
    for item, e in zip(doc["iterations"], events):
        assert item["iteration"] == e["iteration"] and item["changed"] == []
        assert item["replayed"]["status"] == e["status"] and item["replayed"]["target_px"] == (e["target"] or {}).get("px")
        assert item["replayed"]["exposure_fraction"] == e["exposure_fraction"] and item["replayed"]["confidence"] == e["confidence"]
    assert json.loads((tmp_path / "rp" / "replay.json").read_text())["decisions"] == len(events)
    assert "0 changed" in (tmp_path / "rp" / "replay.html").read_text()


def test_new_params_change_the_decisions_and_say_where(recorded, tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text("profile: {target_in_group: centre}\n")
    r = run_spm("replay", recorded, "--params", params, "-o", tmp_path / "rp")
    assert r.code == 0, r.err
    doc = json.loads((tmp_path / "rp" / "replay.json").read_text())
    assert doc["changed"] >= 1 and doc["overrides"] == {"profile": {"target_in_group": "centre"}}
    changed = [i for i in doc["iterations"] if i["changed"]]
    assert all(i["recorded"][k] != i["replayed"][k] for i in changed for k in i["changed"])
    assert f"iteration {changed[0]['iteration'] + 1}: {changed[0]['changed'][0]}" in r.out
    assert "→" in (tmp_path / "rp" / "replay.html").read_text()


def test_bad_inputs(recorded, tmp_path, capsys):
    def replay(*args):  # the real CLI, in this process
        code = main(["replay", *map(str, args)])
        return code, capsys.readouterr().err

    bad = tmp_path / "bad.yaml"
    bad.write_text("profile: {target_in_grup: centre}\n")
    code, err = replay(recorded, "--params", bad, "-o", tmp_path / "x")
    assert code == 2 and str(bad) in err and "profile.target_in_grup: Extra inputs are not permitted" in err
    bad.write_text("profile: [1,\n")
    code, err = replay(recorded, "--params", bad, "-o", tmp_path / "x")
    assert code == 2 and f"{bad}:" in err and "not YAML" in err
    code, err = replay(tmp_path, "-o", tmp_path / "x")
    assert code == 2 and "not a run record (no events.jsonl)" in err
    code, err = replay(recorded, "--subtask", "nope", "-o", tmp_path / "x")
    assert code == 2 and "--subtask nope: not a subtask of the record" in err
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "events.jsonl").write_text((recorded / "events.jsonl").read_text())
    code, err = replay(broken, "-o", tmp_path / "x")
    first = perception_events(recorded)[0]["stereo_pair"]["left"]
    assert code == 2 and str(broken / first) in err and "is missing" in err and "Traceback" not in err


def test_a_bad_record_setting_is_refused_at_its_line(tmp_path):
    wf = small_workflow(tmp_path)
    text = wf.read_text().replace("setup:\n", "setup:\n  record: {images: some}\n", 1)
    wf.write_text(text)
    line = text.splitlines().index("  record: {images: some}") + 1
    r = run_spm("validate", wf)
    assert r.code == 2 and f"{wf}:{line}:" in r.err and "setup.record.images" in r.err


def _context(tmp_path, mode: str) -> RunContext:
    plan = SimpleNamespace(spec=SimpleNamespace(id="sub"))
    return RunContext(plan, [], None, {}, RunRecorder(tmp_path / mode), {}, record_images=mode)


@pytest.mark.parametrize("mode", ["decisions", "all", "none"])
def test_stereo_pairs_are_kept_as_the_setting_says(tmp_path, mode):
    ctx = _context(tmp_path, mode)
    rng = np.random.default_rng(1)
    frame = StereoFrame(rng.integers(0, 256, (24, 32, 3), dtype=np.uint8), rng.integers(0, 256, (24, 32, 3), dtype=np.uint8), 0.0, "stereo")
    other = StereoFrame(frame.right.copy(), frame.left.copy(), 1.0, "stereo")
    kept = ctx.save_stereo_pair(frame, "iter_000")
    undecided = ctx.save_stereo_pair(other, "capture_001", decision=False)
    files = sorted(p.name for p in (tmp_path / mode / "images").glob("*.png")) if (tmp_path / mode / "images").is_dir() else []
    if mode == "none":
        assert kept is None and undecided is None and files == []
        return
    assert kept == {"left": "images/sub_iter_000_left.png", "right": "images/sub_iter_000_right.png"}
    assert ctx.save_stereo_pair(frame, "again") == kept  # a frame already kept is not written twice
    assert (undecided is not None) == (mode == "all")
    for side in ("left", "right"):
        assert np.array_equal(cv2.imread(str(tmp_path / mode / kept[side]), cv2.IMREAD_UNCHANGED), getattr(frame, side))  # lossless
    assert len(files) == (4 if mode == "all" else 2)
    ctx.recorder.close()


def test_a_sweep_varies_perception_params_over_recorded_runs(recorded, tmp_path):
    spec = tmp_path / "replay.yaml"
    spec.write_text(f"""sweep: 1
replay: {recorded}
samples: 1
vary:
  target_in_group: {{path: profile.target_in_group, grid: [shallowest, centre, nowhere]}}
""")
    out = tmp_path / "out"
    r = run_spm("sweep", spec, "-o", out, "--workers", "1", timeout=300)
    assert r.code == 0, r.err
    import pyarrow.parquet as pq

    rows = {row["target_in_group"]: row for row in pq.read_table(out / "results.parquet").to_pylist()}
    decisions = len(perception_events(recorded))
    assert rows["shallowest"]["status"] == "unchanged" and rows["shallowest"]["success"] and rows["shallowest"]["decisions"] == decisions
    assert rows["centre"]["status"] == "changed" and rows["centre"]["changed"] >= 1 and rows["centre"]["changed_target"] >= 1
    assert rows["nowhere"]["status"] == "invalid" and "profile.target_in_group" in rows["nowhere"]["reason"]
    assert all(row["run"] == str(recorded.resolve()) for row in rows.values())
    assert json.loads((out / rows["centre"]["run_dir"] / "replay.json").read_text())["overrides"] == {"profile": {"target_in_group": "centre"}}
    assert "replayed run" in (out / "sweep.html").read_text()
