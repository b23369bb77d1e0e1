"""Per-stage latency of the blunt-dissection perception at 640x480, against bare ``cv2.StereoSGBM``.

What it measures
    On stereo pairs rendered from the ground-truth phantom (tissue texture, the paper's rig: 640x480,
    50 mm baseline, 350 mm), the wall time of each stage of the pipeline the subtask runs on every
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
    .venv/bin/python bench/perception.py [--frames 30] [--json-only]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import cv2
import numpy as np

from backends.phantom import Phantom, PhantomParams, StereoRigParams, render
from spm.perception.calibration import StereoCalibration
from spm.perception.disparity import matcher
from spm.perception.params import DisparityParams, StereoParams
from subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams, DissectionPipeline, disparity_range


def frames(n: int):
    rig = StereoRigParams()
    out = []
    for i in range(n):
        ph = Phantom(PhantomParams(texture="tissue", rotation_deg=(i * 13) % 60, distance_mm=350.0, seed=i))
        out.append((ph, render(ph, rig, np.random.default_rng(i))))
    return rig, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--json-only", action="store_true")
    args = ap.parse_args()
    rig, pairs = frames(args.frames)
    w, h = rig.image_size_px
    calib = StereoCalibration.rectified_pinhole((w, h), rig.focal_px, rig.baseline_mm)
    lo, num = disparity_range(rig.focal_px, rig.baseline_mm, 290.0, 420.0)
    dparams = DisparityParams(min_disparity=lo, num_disparities=num)
    params = BluntDissectionPerceptionParams(stereo=StereoParams(disparity=dparams))
    bare = matcher(dparams)
    pipeline = DissectionPipeline(calib, params, rectify=True)
    full_frame = DissectionPipeline(calib, params.model_copy(update={"roi_only": False}), rectify=True)
    stages: dict[str, list[float]] = {k: [] for k in ("rectify", "disparity", "confidence", "profile_target", "total", "total_full_frame", "bare_sgbm")}
    refused = 0
    pipeline.locate(pairs[0][1].left, pairs[0][1].right, pairs[0][1].line_px[0], pairs[0][1].line_px[-1])  # maps built once, as in a run
    for ph, fr in pairs:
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
    if not args.json_only:
        err = sys.stderr
        err.write(f"perception latency at {w}x{h}, {len(pairs)} phantom frames, disparity {lo}..{lo + num} px\n")
        err.write(f"{'stage':<16}{'median ms':>11}{'best ms':>10}\n" + "-" * 37 + "\n")
        for k, v in summary["stages_ms"].items():
            err.write(f"{k:<16}{v['median']:>11.2f}{v['best']:>10.2f}\n")
        err.write(f"\ntotal / bare SGBM: {summary['total_over_bare_sgbm']:.2f}x (goal <= 1.2x: {'met' if summary['goal_ratio_at_most_1_2'] else 'MISSED'})\n")
        err.write(f"frames per second: {summary['fps']:.1f} (goal >= 10: {'met' if summary['goal_fps_at_least_10'] else 'MISSED'})\n")
        err.write(f"refused frames: {refused} of {len(pairs)}\n")
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
