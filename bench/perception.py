"""Per-stage latency of the blunt-dissection perception, against bare ``cv2.StereoSGBM``, at the
paper's 640x480 and at a stereo laparoscope's 1280x1024.

What it measures
    On stereo pairs rendered from the ground-truth phantom (tissue texture; the paper's rig: 640x480,
    50 mm baseline, 350 mm; and a laparoscope's: 1280x1024, f 1100 px, 4.5 mm baseline, 100 mm, a
    +-88 px (8 mm) cross window), the wall time of each stage of the pipeline the subtask runs on every
    capture: rectify (remap with cached maps: the whole left image, the right one over the band),
    disparity (SGBM over the band around the dissection line, widened by the search range, with the
    z-buffer left-right check), confidence (per-pixel map), profile + target (the paper's
    algorithm), and the total; and, measured in the same run on the same frames, bare
    ``cv2.StereoSGBM.compute`` with the same matcher settings (range, block size, mode). Reported:
    median and best per stage (ms), the total as a ratio to bare SGBM, and frames per second.
    ``total_full_frame`` is the same pipeline matching the whole image instead of the band.
    Goals: total at most 1.2x bare SGBM; at least 10 frames per second on these two cores.

How to run
    make bench
    .venv/bin/python bench/perception.py [--frames 30] [--json-only] [--no-docs]

The tables go to stderr and into this benchmark's section of docs/benchmarks.md (not with
--json-only or --no-docs); the JSON to stdout.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import dataclass

import _docs  # bench/ is on sys.path: this file runs as a script
import cv2
import numpy as np

from spm.perception.calibration import StereoCalibration
from spm.perception.disparity import matcher
from spm.perception.params import DisparityParams, StereoParams
from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, render
from spm_builtins.backends.phantom.rig import LAPAROSCOPE_RIG, PAPER_RIG_1200
from spm_builtins.backends.phantom.worlds import phantom_for_rig
from spm_builtins.subtasks.blunt_dissection.perception import DissectionPerceptionParams
from spm_builtins.subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams, DissectionPipeline, disparity_range


@dataclass(frozen=True)
class Setup:
    """One rig at one working distance, with the depth range the user gives and the cross window
    that suits its pixels per mm (None: the paper's +-20 px)."""

    name: str
    rig: StereoRigParams
    distance_mm: float
    depth_range_mm: tuple[float, float]
    cross_half_width_px: int | None = None
    fitted_phantom: bool = False
    """A phantom sized to the rig's view (spm_builtins.backends.phantom.worlds.phantom_for_rig); False: the
    default 100 x 80 mm phantom of the paper's experiments."""


SETUPS = (
    Setup("paper (640x480, f 1200 px, 350 mm)", PAPER_RIG_1200, 350.0, (290.0, 420.0)),
    Setup("laparoscope (1280x1024, f 1100 px, 4.5 mm, 100 mm)", LAPAROSCOPE_RIG, 100.0, (80.0, 120.0), cross_half_width_px=88, fitted_phantom=True),
)


def frames(setup: Setup, n: int):
    out = []
    for i in range(n):
        fields = dict(texture="tissue", rotation_deg=float((i * 13) % 60), seed=i)
        params = phantom_for_rig(setup.rig, setup.distance_mm, **fields) if setup.fitted_phantom else PhantomParams(distance_mm=setup.distance_mm, **fields)
        ph = Phantom(params)
        out.append(render(ph, setup.rig, np.random.default_rng(i)))
    return out


def measure(setup: Setup, n: int) -> dict:
    """Median and best per stage over ``n`` frames, the pipeline against bare SGBM on the same frames."""
    rig, pairs = setup.rig, frames(setup, n)
    w, h = rig.image_size_px
    calib = StereoCalibration.rectified_pinhole((w, h), rig.focal_px, rig.baseline_mm)
    lo, num = disparity_range(rig.focal_px, rig.baseline_mm, *setup.depth_range_mm)
    dparams = DisparityParams(min_disparity=lo, num_disparities=num)
    profile = {} if setup.cross_half_width_px is None else {"cross_half_width_px": setup.cross_half_width_px}
    params = BluntDissectionPerceptionParams(stereo=StereoParams(disparity=dparams), profile=DissectionPerceptionParams(**profile))
    bare = matcher(dparams)
    pipeline = DissectionPipeline(calib, params, rectify=True)
    full_frame = DissectionPipeline(calib, params.model_copy(update={"roi_only": False}), rectify=True)
    stages: dict[str, list[float]] = {k: [] for k in ("rectify", "disparity", "confidence", "profile_target", "total", "total_full_frame", "bare_sgbm")}
    refused = 0
    pipeline.locate(pairs[0].left, pairs[0].right, pairs[0].line_px[0], pairs[0].line_px[-1])  # maps built once, as in a run
    for fr in pairs:
        gl, gr = cv2.cvtColor(fr.left, cv2.COLOR_BGR2GRAY), cv2.cvtColor(fr.right, cv2.COLOR_BGR2GRAY)
        t0 = time.perf_counter()
        bare.compute(gl, gr)
        stages["bare_sgbm"].append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        located = pipeline.locate(fr.left, fr.right, fr.line_px[0], fr.line_px[-1])
        stages["total"].append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        full_frame.locate(fr.left, fr.right, fr.line_px[0], fr.line_px[-1])
        stages["total_full_frame"].append((time.perf_counter() - t0) * 1e3)
        t = located.timings_ms
        for key, name in (("rectify", "rectify_ms"), ("disparity", "disparity_ms"), ("confidence", "confidence_ms"), ("profile_target", "profile_ms")):
            stages[key].append(t[name])
        refused += located.result.status != "ok"
    summary = {
        "setup": setup.name,
        "frames": len(pairs),
        "image_size_px": [w, h],
        "disparity_range_px": [lo, lo + num],
        "stages_ms": {k: {"median": round(statistics.median(v), 2), "best": round(min(v), 2)} for k, v in stages.items()},
        "refused_frames": refused,
    }
    total, base = summary["stages_ms"]["total"]["median"], summary["stages_ms"]["bare_sgbm"]["median"]
    summary["total_over_bare_sgbm"] = round(total / base, 3)
    summary["fps"] = round(1000.0 / total, 1)
    summary["goal_ratio_at_most_1_2"] = summary["total_over_bare_sgbm"] <= 1.2
    summary["goal_fps_at_least_10"] = summary["fps"] >= 10
    return summary


def report(summary: dict, err=sys.stderr) -> None:
    lo, hi = summary["disparity_range_px"]
    err.write(f"\nperception latency, {summary['setup']}: {summary['frames']} phantom frames, disparity {lo}..{hi} px\n")
    err.write(f"{'stage':<16}{'median ms':>11}{'best ms':>10}\n" + "-" * 37 + "\n")
    for k, v in summary["stages_ms"].items():
        err.write(f"{k:<16}{v['median']:>11.2f}{v['best']:>10.2f}\n")
    err.write(f"total / bare SGBM: {summary['total_over_bare_sgbm']:.2f}x (goal <= 1.2x: {'met' if summary['goal_ratio_at_most_1_2'] else 'MISSED'})\n")
    err.write(f"frames per second: {summary['fps']:.1f} (goal >= 10: {'met' if summary['goal_fps_at_least_10'] else 'MISSED'})\n")
    err.write(f"refused frames: {summary['refused_frames']} of {summary['frames']}\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30, help="frames per setup (default: %(default)s)")
    ap.add_argument("--json-only", action="store_true")
    _docs.add_docs_arguments(ap)
    args = ap.parse_args()
    results = []
    with _docs.BenchSection("perception", "perception.py", sys.argv[1:], args.docs, enabled=not (args.json_only or args.no_docs)):
        for setup in SETUPS:
            results.append(measure(setup, args.frames))
            if not args.json_only:
                report(results[-1], sys.stderr)
    print(json.dumps({"setups": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
