"""Small sweeps for the tests: the Calot workflow on 320 x 240 images, one dissection iteration
per sample (a few seconds of a worker each), with the phantom's clicks and ground truth."""

from __future__ import annotations

import json
import time
from pathlib import Path

from conftest import ROOT

SMALL_SPEC = """sweep: 1
workflow: {workflow}
backend: dry-run
seed: {seed}
samples: {samples}
set:
  setup.cameras.stereo.image_size_px: [320, 240]
  setup.cameras.stereo.focal_px: 600
  subtasks.dissect_calot_triangle.params.max_iterations: {iterations}
vary:
  texture: {{path: setup.scene.phantom.texture, cycle: [tissue, kraft]}}
  rotation_deg: {{path: setup.scene.phantom.rotation_deg, uniform: [0, 40], stratified: true, round: 1}}
  distance_mm: {{path: setup.scene.phantom.distance_mm, uniform: [320, 380], stratified: true, round: 1}}
  click_noise_px: {{uniform: [-2, 2], shape: [2, 2]}}
derive:
  - {{fn: line_clicks, with: {{subtask: dissect_calot_triangle, noise_px: $click_noise_px}}}}
  - {{fn: around, with: {{path: subtasks.dissect_calot_triangle.params.depth_range_mm, value: $distance_mm, below: 60, above: 70}}}}
  - {{fn: shift, with: {{paths: [setup.scene.arms.psm1.position_mm.2, setup.scene.arms.psm2.position_mm.2], value: $distance_mm, reference: 350}}}}
measure:
  - {{fn: phantom_truth, with: {{arm: psm1}}}}
report: {{error: line_mm, error_goal: 2.0, against: [rotation_deg, distance_mm]}}
"""


def write_spec(folder: Path, samples: int = 4, seed: int = 3, iterations: int = 1, name: str = "small.yaml") -> Path:
    path = folder / name
    path.write_text(SMALL_SPEC.format(workflow=ROOT / "workflows" / "cholecystectomy.yaml", seed=seed, samples=samples, iterations=iterations))
    return path


def table_rows(out: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return pq.read_table(out / "results.parquet").to_pylist()


def attempts(out: Path, sample_id: str) -> list[dict]:
    path = out / "attempts" / f"{sample_id}.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []


def wait_for(predicate, timeout_s: float, what: str, poll_s: float = 0.1):
    """Poll ``predicate`` until it returns something true (returned), or fail after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def first_started(out: Path) -> tuple[str, int] | None:
    """(sample id, worker pid) of a sample whose attempt has started and has no result yet."""
    folder = out / "attempts"
    if not folder.is_dir():
        return None
    done = {p.stem for p in (out / "table").glob("*.parquet")} if (out / "table").is_dir() else set()
    for f in sorted(folder.glob("*.jsonl")):
        lines = f.read_text().splitlines()
        if lines and f.stem not in done:
            return f.stem, json.loads(lines[-1])["pid"]
    return None
