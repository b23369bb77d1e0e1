"""Benchmark of the phantom stereo renderer: milliseconds per stereo pair, per texture.

What it measures
    For each texture (checkerboard, kraft, tissue, plain, specular), on the default phantom
    (100 x 80 mm at 350 mm, 60 mm line, rotated 20 deg, tilted 10 deg) and the default rig
    (640 x 480, focal 1200 px, baseline 50 mm, noise sigma 1), the wall time of:

    - ``create``: ``Phantom(params)``, i.e. generating the texture (once per phantom);
    - ``first``: the first ``render`` (ray tables for the pose, shading maps on the whole grid);
    - ``static``: ``render`` of an unchanged phantom: ray casting both views, sampling the shaded
      texture (and the highlight maps), sensor noise, the left view's ground truth;
    - ``dissected``: ``dissect`` followed by ``render``: the groove changed, so the depth field and
      the shading around the groove are recomputed first. This is the closed-loop case.

    Each is repeated N times (median and best reported; ``create`` and ``first`` on fresh phantoms).
    The target is at most 100 ms per stereo pair (median) for ``static`` and ``dissected``.

How to run
    .venv/bin/python bench/render.py                 # table on stderr (and in docs/benchmarks.md), JSON on stdout
    .venv/bin/python bench/render.py --no-docs       # the same, docs/benchmarks.md left as it is
    .venv/bin/python bench/render.py --json-only
    .venv/bin/python bench/render.py --repeat 30 --textures tissue,specular

The exit code is 0 whether or not the target is met (a benchmark, not a test).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import _docs  # bench/ is on sys.path: this file runs as a script
import cv2
import numpy as np

from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams
from spm_builtins.backends.phantom.renderer import StereoRenderer

TEXTURES = ("checkerboard", "kraft", "tissue", "plain", "specular")
TARGET_MS = 100.0


def _ms(fn) -> float:
    t = time.perf_counter()
    fn()
    return (time.perf_counter() - t) * 1e3


def bench_texture(texture: str, rig: StereoRigParams, repeat: int) -> dict:
    params = PhantomParams(texture=texture, rotation_deg=20.0, tilt_deg=10.0)
    create, first = [], []
    for i in range(max(repeat // 5, 2)):
        holder = {}
        create.append(_ms(lambda holder=holder, i=i: holder.setdefault("p", Phantom(params.model_copy(update={"seed": i})))))
        renderer = StereoRenderer(rig)  # fresh: no cached ray tables
        first.append(_ms(lambda renderer=renderer, holder=holder: renderer.render(holder["p"])))
    phantom = holder["p"]
    rng = np.random.default_rng(0)
    static = [_ms(lambda: renderer.render(phantom, rng)) for _ in range(repeat)]
    positions = np.linspace(5.0, phantom.line_length_mm - 5.0, repeat)
    dissected = [_ms(lambda s=s: (phantom.dissect(phantom.segment.point(s), 40.0), renderer.render(phantom, rng))) for s in positions]
    row = {"texture": texture}
    for name, times in (("create", create), ("first", first), ("static", static), ("dissected", dissected)):
        row[f"{name}_median_ms"] = round(statistics.median(times), 2)
        row[f"{name}_best_ms"] = round(min(times), 2)
    row["meets_target"] = max(row["static_median_ms"], row["dissected_median_ms"]) <= TARGET_MS
    return row


def run(textures: list[str], repeat: int) -> dict:
    rig = StereoRigParams()
    rows = [bench_texture(t, rig, repeat) for t in textures]
    return {
        "benchmark": "phantom stereo render",
        "image_size_px": rig.image_size_px,
        "focal_px": rig.focal_px,
        "baseline_mm": rig.baseline_mm,
        "repeat": repeat,
        "target_ms_per_pair": TARGET_MS,
        "all_meet_target": all(r["meets_target"] for r in rows),
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__, "cpus": os.cpu_count(), "cv2_threads": cv2.getNumThreads()},
        "results": rows,
    }


def table(report: dict) -> str:
    w, h = report["image_size_px"]
    lines = [
        f"phantom stereo render, {w}x{h}, median (best) ms per pair over {report['repeat']} runs; target <= {report['target_ms_per_pair']:.0f} ms",
        "",
        "| texture | create | first render | static render | dissect + render | target |",
        "| --- | ---: | ---: | ---: | ---: | :---: |",
    ]
    for r in report["results"]:
        cell = lambda k, r=r: f"{r[k + '_median_ms']:.1f} ({r[k + '_best_ms']:.1f})"
        lines.append(f"| {r['texture']} | {cell('create')} | {cell('first')} | {cell('static')} | {cell('dissected')} | {'met' if r['meets_target'] else 'NOT met'} |")
    lines.append("")
    lines.append("verdict: " + ("every texture within the target" if report["all_meet_target"] else "target NOT met for some texture"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Benchmark spm_builtins.backends.phantom.render per texture.")
    ap.add_argument("--textures", default=",".join(TEXTURES), help="comma-separated textures (default: %(default)s)")
    ap.add_argument("--repeat", type=int, default=20, help="renders per measurement (default: %(default)s)")
    ap.add_argument("--json-only", action="store_true", help="print only the JSON object (no table)")
    _docs.add_docs_arguments(ap)
    argv = sys.argv[1:] if argv is None else argv
    args = ap.parse_args(argv)
    textures = [t.strip() for t in args.textures.split(",") if t.strip()]
    if not textures or any(t not in TEXTURES for t in textures):
        ap.error(f"--textures takes some of {', '.join(TEXTURES)}")
    if args.repeat < 2:
        ap.error("--repeat must be at least 2")
    with _docs.BenchSection("render", "render.py", argv, args.docs, enabled=not (args.json_only or args.no_docs)):
        report = run(textures, args.repeat)
        if not args.json_only:
            print(table(report), file=sys.stderr)
            sys.stderr.flush()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
