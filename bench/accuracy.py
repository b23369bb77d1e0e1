"""Accuracy of the stereo perception and the dissection-profile finder against ground truth: the
experiments of Elek, Nagy et al. 2017 (blunt dissection) on the phantom, plus real data.

What it measures
    1. depth     planar targets (plain, checkerboard; tissue for reference) at 250..500 mm, the
                 phantom facing the camera (tilt 0) and tilted 15 deg: absolute depth error of
                 StereoPipeline over the flat phantom pixels (away from the groove, >= 10 px inside
                 the phantom's outline, with a true correspondence), the valid fraction, and
                 whether the stereo check (region = the band around the line) or the dissection
                 finder refuses. Paper: 4.1 mm mean (0.7 mm std) at ~350 mm.
    2. rotation  the located profile (DissectionPipeline.locate, line end points perturbed by up to
                 +-3 px as a surgeon's clicks) vs the true groove bottom at rotations 0..60 deg,
                 tissue texture: in-plane error (px in the image, mm in the phantom plane), 3-D
                 error, groove depth error. Goal: no measurable rotation sensitivity.
    3. texture   checkerboard, kraft, tissue, plain, specular: errors where it works, refusals
                 (with reasons) where it does not. Goals: every feature-poor (plain) case refused;
                 never a target > 2 mm from the true line reported (status ok).
    4. targets   25 single-dissection targets (5 phantoms x 5 successive targets: the finder's
                 next target, then a dissection at the true line point under it): 3-D distance to
                 the true groove bottom, in-plane (lateral) and depth components; hits within 2 mm.
                 Paper: 21 of 25 on target, misses <= 3 mm (the robot's execution included).
                 Goals: mean < 1 mm, >= 24 of 25 within 2 mm.
    5. real      Middlebury Cones (bad-2.0, bad-4.0, MAE; ours vs plain OpenCV SGBM measured in
                 the same run) and the Open-CAS porcine frame (depth error at the CT points).

    6. worlds    the finder on worlds it was not tuned on (bench/_worlds.py): TUNE and HELD_OUT
                 texture splits (procedural and photo textures), the ray caster and PyBullet's
                 TinyRenderer, the paper's rigs (f 650 / 1200 px) and a stereo laparoscope's,
                 rotations 0/30/60, ideal / asymmetric / bent grooves, clicks up to 5 px off; the
                 paper's method read directly on the same images (bench/_paper_method.py); tables by
                 split, renderer, rig, texture, rotation and geometry, and the reliability diagram
                 of the confidence with its expected calibration error. ``--fit-error-model`` fits
                 the expected-error weights on the TUNE split.

The SGBM search range of the phantom experiments comes from the expected depth range
(distance +- ``--depth-margin-mm``) through
:func:`spm_builtins.subtasks.blunt_dissection.pipeline.disparity_range`. DissectionPipeline.locate matches only the
band around the line (``roi_only``, the default); experiment 1 also runs StereoPipeline on the full
frame to measure depth over the whole plane.

How to run
    .venv/bin/python bench/accuracy.py            # tables on stderr (and in docs/benchmarks.md), JSON on stdout
    .venv/bin/python bench/accuracy.py --no-docs  # the same, docs/benchmarks.md left as it is
    .venv/bin/python bench/accuracy.py --quick    # fewer seeds in experiments 1-4
    .venv/bin/python bench/accuracy.py --only worlds --renderers raycast   # the worlds, one renderer
    .venv/bin/python bench/accuracy.py --out DIR --only depth,targets

Figures (PNG, OpenCV drawing) go to ``--out`` (default bench/out/accuracy/). The exit code is 0
whether or not the goals are met (a benchmark, not a test).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _docs
from _common import (
    PALETTE,
    Chart,
    abs_stats,
    band_mask,
    caption,
    colour_bar,
    colour_map,
    montage,
    plain_sgbm,
    point_to_polyline,
    rounded,
    table,
)

from spm.perception.calibration import StereoCalibration
from spm.perception.confidence import region_confidence
from spm.perception.disparity import compute_disparity
from spm.perception.params import DisparityParams, StereoParams
from spm.perception.rectify import Rectifier
from spm.perception.stereo import StereoPipeline
from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, render
from spm_builtins.subtasks.blunt_dissection.pipeline import (
    BluntDissectionPerceptionParams,
    DissectionPipeline,
    disparity_range,
)

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"
RIG = StereoRigParams()
F_PX, B_MM = RIG.focal_px, RIG.baseline_mm
SIZE = (int(RIG.image_size_px[0]), int(RIG.image_size_px[1]))
CALIB = StereoCalibration.rectified_pinhole(SIZE, F_PX, B_MM)
TEXTURES = ("checkerboard", "kraft", "tissue", "plain", "specular")
CLICK_PX = 3.0
"""The surgeon's clicks land within +-CLICK_PX of the true line ends (uniform, each axis)."""
HIT_MM = 2.0
JAW_DEG = 40.0
PAPER = {
    "depth_mean_mm_at_350": 4.1, "depth_std_mm_at_350": 0.7,
    "robot_in_plane_mm": 2.2, "robot_depth_mm": 1.0,
    "hits_of_25": 21, "max_miss_mm": 3.0,
}


# =============================================================================== shared scene code


class Context:
    def __init__(self, margin_mm: float):
        self.margin_mm = margin_mm
        self._pipes: dict[float, DissectionPipeline] = {}

    def range_for(self, distance_mm: float) -> tuple[int, int]:
        return disparity_range(F_PX, B_MM, distance_mm - self.margin_mm, distance_mm + self.margin_mm)

    def pipe(self, distance_mm: float) -> DissectionPipeline:
        if distance_mm not in self._pipes:
            mn, nd = self.range_for(distance_mm)
            params = BluntDissectionPerceptionParams(stereo=StereoParams(disparity=DisparityParams(min_disparity=mn, num_disparities=nd)))
            self._pipes[distance_mm] = DissectionPipeline(CALIB, params, rectify=False)
        return self._pipes[distance_mm]


def make_phantom(texture: str, seed: int, distance_mm: float = 350.0, rotation_deg: float = 0.0, tilt_deg: float = 0.0,
                 dissections: int = 6) -> Phantom:
    """A phantom with the default 2 mm x 6 mm groove, deepened by ``dissections`` random bites
    (jaw 40 deg, seeded) so that the true depth varies along the line (about 2..5 mm)."""
    ph = Phantom(PhantomParams(texture=texture, distance_mm=distance_mm, rotation_deg=rotation_deg % 360, tilt_deg=tilt_deg, seed=seed))
    rng = np.random.default_rng(10_000 + seed)
    for s in rng.uniform(3.0, ph.line_length_mm - 3.0, dissections):
        ph.dissect(ph.segment.point(s), jaw_open_deg=JAW_DEG)
    return ph


def clicks(frame, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    w, h = SIZE
    lim = lambda p: np.clip(p, [0, 0], [w - 1, h - 1])
    return lim(frame.line_px[0] + rng.uniform(-CLICK_PX, CLICK_PX, 2)), lim(frame.line_px[-1] + rng.uniform(-CLICK_PX, CLICK_PX, 2))


def profile_errors(ph: Phantom, frame, result) -> dict:
    """Profile vs the true groove bottom: in-plane px (image), in-plane mm (lateral offset in the
    phantom plane), 3-D mm, groove depth error (measured - true, mm)."""
    if result.status != "ok" or len(result.profile_px) == 0:
        return {}
    ppx, pmm = result.profile_px, result.profile_mm
    ok = np.isfinite(pmm).all(axis=1)
    d_px = point_to_polyline(ppx, frame.line_px)
    d_3d = np.full(len(pmm), np.nan)
    d_3d[ok] = point_to_polyline(pmm[ok], frame.line_mm)
    sr = np.full((len(pmm), 2), np.nan)
    sr[ok] = [ph.line_position(p) for p in pmm[ok]]
    true_depth = np.asarray(ph.groove_depth_at(np.nan_to_num(sr[:, 0])), float)
    groove_err = result.groove_depth_mm - np.where(ok, true_depth, np.nan)
    return {
        "in_plane_px_mean": float(np.mean(d_px)), "in_plane_px_max": float(np.max(d_px)),
        "in_plane_mm_mean": float(np.nanmean(np.abs(sr[:, 1]))), "in_plane_mm_max": float(np.nanmax(np.abs(sr[:, 1]))),
        "error_3d_mm_mean": float(np.nanmean(d_3d)),
        "groove_depth_bias_mm": float(np.nanmean(groove_err)), "groove_depth_mae_mm": float(np.nanmean(np.abs(groove_err))),
        "true_depth_mm_range": [float(np.nanmin(true_depth)), float(np.nanmax(true_depth))],
    }


def target_errors(ph: Phantom, frame, target: dict | None) -> dict:
    """The target's mm point vs the true groove bottom: 3-D distance, lateral (in the phantom
    plane) and depth (along the plane normal, target w - true depth: negative = short of the bottom)."""
    if target is None:
        return {}
    t = np.asarray(target["mm"], float)
    s, r = ph.line_position(t)
    w = float(ph.pose.to_plane(t)[2])
    return {"error_3d_mm": float(point_to_polyline(t[None], frame.line_mm)[0]), "lateral_mm": r, "depth_mm": w - ph.groove_depth_at(s),
            "s_mm": s, "px_error": float(point_to_polyline(np.asarray(target["px"], float)[None], frame.line_px)[0])}


def overlay(result, left, frame, crop_to_line: bool = True, scale: float = 1.0) -> np.ndarray:
    """result.draw(left) plus the true groove-bottom line (blue), optionally cropped around it."""
    img = result.draw(left)
    pts = np.round(frame.line_px * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(img, [pts], False, (255, 80, 0), 1, cv2.LINE_AA, 4)
    if crop_to_line:
        c = frame.line_px.mean(axis=0)
        w, h = 300, 225
        x0 = int(np.clip(c[0] - w / 2, 0, SIZE[0] - w))
        y0 = int(np.clip(c[1] - h / 2, 0, SIZE[1] - h))
        img = img[y0:y0 + h, x0:x0 + w]
    if scale != 1.0:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
    return img


def stereo_verdict(left, disparity, region, params: StereoParams) -> str | None:
    """StereoPipeline.process's decision for ``region`` (its reason, or the confidence below
    ``min_confidence``), on an already computed disparity."""
    rc = region_confidence(left, disparity, region, params.confidence)
    if rc.reason is None and rc.confidence < params.min_confidence:
        return f"confidence {rc.confidence:.2f} below {params.min_confidence:.2f}"
    return rc.reason


def _f(v, d=2):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else round(float(v), d)


# =============================================================================== 1. depth on planes


def exp_depth(ctx: Context, seeds: list[int], out: Path) -> dict:
    distances = [250, 300, 350, 400, 450, 500]
    textures = ["plain", "checkerboard", "tissue"]
    tilts = [0.0, 15.0]
    rows, tiles = [], {}
    for tex in textures:
        for tilt in tilts:
            for dist in distances:
                errs, valid_fr, stereo_refused, plane_refused, diss_refused, reasons, confs, wrong = [], [], 0, 0, 0, set(), [], 0
                for seed in seeds:
                    ph = make_phantom(tex, seed, dist, rotation_deg=0.0, tilt_deg=tilt, dissections=0)
                    fr = render(ph, RIG, np.random.default_rng(seed))
                    pipe = ctx.pipe(dist)
                    start, end = clicks(fr, np.random.default_rng(seed + 7))
                    band = band_mask(fr.depth_mm.shape, start, end, pipe.params.profile.cross_half_width_px)
                    st = pipe.stereo.process(fr.left, fr.right, region=band)
                    disp = st.data["disparity"]
                    # evaluation mask: flat, inside the outline, with a true correspondence
                    on = np.isfinite(fr.depth_mm)
                    inner = cv2.erode(on.astype(np.uint8), np.ones((21, 21), np.uint8)).astype(bool)
                    uv = np.nan_to_num(fr.uv_mm)
                    groove = np.asarray(ph.height_at(uv[..., 0], uv[..., 1])) < -1e-6
                    groove = cv2.dilate(groove.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
                    mask = inner & ~groove & np.isfinite(fr.disparity_px)
                    with np.errstate(divide="ignore", invalid="ignore"):
                        z = (F_PX * B_MM) / disp
                    good = mask & np.isfinite(z)
                    errs.append((z - fr.depth_mm)[good])
                    valid_fr.append(good.sum() / max(mask.sum(), 1))
                    stereo_refused += st.reason is not None
                    plane = stereo_verdict(fr.left, disp, mask, pipe.params.stereo)
                    plane_refused += plane is not None
                    loc = pipe.locate(fr.left, fr.right, start, end)
                    diss_refused += loc.result.status == "refused"
                    te = target_errors(ph, fr, loc.result.target)
                    wrong += bool(te and te["error_3d_mm"] > HIT_MM)
                    confs.append(loc.result.confidence)
                    for tag, why in (("stereo, band", st.reason), ("stereo, plane", plane)):
                        if why:
                            reasons.add(f"{tag}: " + why.split(";")[0].split(":")[0].split("(")[0].strip())
                    if loc.result.reason:
                        reasons.add("dissection: " + loc.result.reason.split(";")[0].split("(")[0].strip())
                    if dist == 350 and tilt == tilts[-1] and seed == seeds[0]:
                        err_img = np.where(good, np.abs(z - fr.depth_mm), np.nan)
                        tiles[tex] = (fr.left, err_img, mask)
                e = np.concatenate(errs)
                s = abs_stats(e)
                gross = float(np.mean(np.abs(e) > 5.0)) if e.size else None
                row = {"texture": tex, "tilt_deg": tilt, "distance_mm": dist, "sgbm_range": list(ctx.range_for(dist)),
                       "n_frames": len(seeds), "pixels": s["n"], "mean_mm": s["mean"], "std_mm": s["std"], "median_mm": s["median"],
                       "p95_mm": s["p95"], "bias_mm": s["bias"], "gross_gt5mm": gross, "valid_fraction": float(np.mean(valid_fr)),
                       "stereo_refused": f"{stereo_refused}/{len(seeds)}", "stereo_plane_refused": f"{plane_refused}/{len(seeds)}",
                       "dissection_refused": f"{diss_refused}/{len(seeds)}", "dissection_wrong_targets": wrong,
                       "dissection_confidence_mean": float(np.mean(confs)), "reasons": sorted(reasons)}
                rows.append(row)
    table("1. depth error on planar targets (flat phantom pixels; |Z_stereo - Z_true|, mm) — paper: 4.1 mm mean (0.7 std) at 350 mm",
          ["texture", "tilt", "dist", "sgbm [min,num]", "mean", "std", "median", "p95", "bias", ">5mm", "valid", "stereo ref plane", "stereo ref band",
           "dissect ref", "wrong tgt"],
          [[r["texture"], int(r["tilt_deg"]), r["distance_mm"], f"[{r['sgbm_range'][0]},{r['sgbm_range'][1]}]", r["mean_mm"], r["std_mm"], r["median_mm"],
            r["p95_mm"], r["bias_mm"], r["gross_gt5mm"], r["valid_fraction"], r["stereo_plane_refused"], r["stereo_refused"], r["dissection_refused"],
            r["dissection_wrong_targets"]] for r in rows])
    print("   stereo ref plane: StereoPipeline's check on the evaluated flat region; band: on the +-20 px band around the line; "
          "dissect ref: DissectionPipeline.locate refused; wrong tgt: status ok with the target > 2 mm from the true line", file=sys.stderr)
    reasons = sorted({x for r in rows for x in r["reasons"]})
    if reasons:
        print("   refusal reasons seen: " + "; ".join(reasons), file=sys.stderr)
    fig = _fig_depth(rows, tiles, textures, tilts, distances)
    cv2.imwrite(str(out / "fig6_depth_error.png"), fig)
    at350 = {f"{r['texture']}_tilt{int(r['tilt_deg'])}": {"mean_mm": r["mean_mm"], "std_mm": r["std_mm"]} for r in rows if r["distance_mm"] == 350}
    return {"rows": rows, "at_350mm": at350, "paper": {"mean_mm": PAPER["depth_mean_mm_at_350"], "std_mm": PAPER["depth_std_mm_at_350"]},
            "figure": "fig6_depth_error.png", "eval_mask": "flat phantom pixels >= 10 px inside the outline, >= 5 px from the groove, with a true correspondence"}


def _fig_depth(rows, tiles, textures, tilts, distances) -> np.ndarray:
    ymax = max(5.0, 1.3 * max(r["mean_mm"] for r in rows if r["mean_mm"] is not None))
    c1 = Chart((620, 420), (230, 520), (0, ymax), "Depth error on planar targets (mean +- std; bars clipped)", "distance (mm)", "|depth error| (mm)")
    c2 = Chart((620, 420), (230, 520), (0, 1.05), "Valid fraction of the evaluated pixels", "distance (mm)", "fraction")
    colours = {t: PALETTE[i] for i, t in enumerate(textures)}
    for tex in textures:
        for tilt in tilts:
            rr = [r for r in rows if r["texture"] == tex and r["tilt_deg"] == tilt]
            xs = [r["distance_mm"] + (4 if tilt else -4) for r in rr]
            lab = f"{tex}, tilt {tilt:g}"
            c1.line(xs, [r["mean_mm"] for r in rr], colours[tex], lab, "o" if tilt == 0 else "s", dashed=tilt == 0)
            c1.errorbars(xs, [r["mean_mm"] for r in rr], [r["std_mm"] for r in rr], colours[tex])
            c2.line(xs, [r["valid_fraction"] for r in rr], colours[tex], lab, "o" if tilt == 0 else "s", dashed=tilt == 0)
    c1.scatter([350], [PAPER["depth_mean_mm_at_350"]], (0, 0, 0), "paper 4.1 +- 0.7 mm", "*", 6)
    c1.errorbars([350], [PAPER["depth_mean_mm_at_350"]], [PAPER["depth_std_mm_at_350"]], (0, 0, 0))
    top = np.hstack([c1.render("tr"), c2.render("br")])
    tl = []
    for tex in textures:
        if tex in tiles:
            left, err, mask = tiles[tex]
            cm = colour_map(err, 0, 2.0)
            blend = cv2.addWeighted(left, 0.35, cm, 0.65, 0)
            blend[~mask] = (left[~mask] * 0.5).astype(np.uint8)
            tl.append(caption(blend, [f"{tex}, 350 mm, tilt {tilts[-1]:g}: |depth error|", "grey = invalid or not evaluated"]))
    tiles_img = montage(tl, len(tl), (400, 300))
    bar = colour_bar(tiles_img.shape[0], 0, 2.0, "mm")
    bottom = np.hstack([tiles_img, bar])
    w = max(top.shape[1], bottom.shape[1])
    pad = lambda im: np.hstack([im, np.full((im.shape[0], w - im.shape[1], 3), 255, np.uint8)])
    return np.vstack([pad(top), pad(bottom)])


# =============================================================================== 2. rotation


def exp_rotation(ctx: Context, seeds: list[int], out: Path) -> dict:
    rotations = [0, 15, 30, 45, 60]
    cases, tiles = [], []
    pipe = ctx.pipe(350.0)
    for rot in rotations:
        for seed in seeds:
            ph = make_phantom("tissue", 100 + seed, 350.0, rotation_deg=rot)
            fr = render(ph, RIG, np.random.default_rng(seed))
            start, end = clicks(fr, np.random.default_rng(1000 * rot + seed))
            loc = pipe.locate(fr.left, fr.right, start, end)
            r = loc.result
            case = {"rotation_deg": rot, "seed": seed, "status": r.status, "confidence": r.confidence, "reason": r.reason,
                    **profile_errors(ph, fr, r), "target": target_errors(ph, fr, r.target), "profile_ms": loc.timings_ms.get("profile_ms")}
            cases.append(case)
            if seed == seeds[0]:
                tiles.append(caption(overlay(r, loc.left_rectified, fr, scale=1.33),
                                     [f"rotation {rot} deg: {r.status}",
                                      f"in-plane {case.get('in_plane_mm_mean', float('nan')):.2f} mm, groove {case.get('groove_depth_bias_mm', float('nan')):+.2f} mm"]))
    per_rot = []
    for rot in rotations:
        cc = [c for c in cases if c["rotation_deg"] == rot and c["status"] == "ok"]
        g = lambda k, cc=cc: [c[k] for c in cc if c.get(k) is not None]
        tg = [c["target"]["error_3d_mm"] for c in cc if c["target"]]
        per_rot.append({"rotation_deg": rot, "ok": f"{len(cc)}/{len(seeds)}",
                        "in_plane_px": float(np.mean(g("in_plane_px_mean"))) if cc else None,
                        "in_plane_mm": float(np.mean(g("in_plane_mm_mean"))) if cc else None,
                        "in_plane_mm_sd": float(np.std(g("in_plane_mm_mean"))) if cc else None,
                        "in_plane_mm_max": float(np.max(g("in_plane_mm_max"))) if cc else None,
                        "error_3d_mm": float(np.mean(g("error_3d_mm_mean"))) if cc else None,
                        "groove_bias_mm": float(np.mean(g("groove_depth_bias_mm"))) if cc else None,
                        "groove_mae_mm": float(np.mean(g("groove_depth_mae_mm"))) if cc else None,
                        "target_3d_mm": float(np.mean(tg)) if tg else None})
    table("2. dissection line vs rotation (tissue, 350 mm, clicks +-3 px; means over seeds)",
          ["rot", "ok", "in-plane px", "in-plane mm", "sd", "max mm", "3-D mm", "groove bias", "groove MAE", "target 3-D"],
          [[p["rotation_deg"], p["ok"], p["in_plane_px"], p["in_plane_mm"], p["in_plane_mm_sd"], p["in_plane_mm_max"], p["error_3d_mm"],
            p["groove_bias_mm"], p["groove_mae_mm"], p["target_3d_mm"]] for p in per_rot])
    sens = {k: _sensitivity(cases, k) for k in ("in_plane_mm_mean", "error_3d_mm_mean", "groove_depth_bias_mm")}
    for k, v in sens.items():
        print(f"   {k}: slope {v['slope_per_60deg']:+.3f} mm per 60 deg (+-{v['se_per_60deg']:.3f} SE), spread of rotation means {v['spread']:.3f} mm -> "
              f"{'no measurable' if v['insensitive'] else 'MEASURABLE'} rotation effect", file=sys.stderr)
    chart = Chart((560, 420), (-5, 65), (-1.5, 1.5), "Profile error vs phantom rotation (mean +- sd over seeds)", "rotation (deg)", "mm")
    for k, lab, col in (("in_plane_mm", "in-plane |offset|", PALETTE[0]), ("error_3d_mm", "3-D distance", PALETTE[1]), ("groove_bias_mm", "groove depth error", PALETTE[2])):
        chart.line([p["rotation_deg"] for p in per_rot], [p[k] for p in per_rot], col, lab)
    chart.errorbars([p["rotation_deg"] for p in per_rot], [p["in_plane_mm"] for p in per_rot], [p["in_plane_mm_sd"] for p in per_rot], PALETTE[0])
    chart.hline(0.0, (0, 0, 0), None, dashed=False)
    mont = montage(tiles, 3, (400, 300))
    c = chart.render("bl")
    h = max(mont.shape[0], c.shape[0])
    padv = lambda im: np.vstack([im, np.full((h - im.shape[0], im.shape[1], 3), 255, np.uint8)])
    cv2.imwrite(str(out / "fig7_profile_rotation.png"), np.hstack([padv(mont), padv(c)]))
    return {"cases": cases, "per_rotation": per_rot, "sensitivity": sens, "figure": "fig7_profile_rotation.png",
            "paper": "insensitive to phantom rotation 0-60 deg"}


def _sensitivity(cases, key) -> dict:
    pts = [(c["rotation_deg"], c[key]) for c in cases if c["status"] == "ok" and c.get(key) is not None]
    x, y = np.array([p[0] for p in pts], float), np.array([p[1] for p in pts], float)
    A = np.c_[x, np.ones_like(x)]
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    dof = max(len(x) - 2, 1)
    s2 = float(np.sum((y - A @ coef) ** 2) / dof)
    se = math.sqrt(s2 / max(np.sum((x - x.mean()) ** 2), 1e-12))
    means = [np.mean(y[x == r]) for r in np.unique(x)]
    slope60, se60 = float(coef[0] * 60), float(se * 60)
    return {"slope_per_60deg": slope60, "se_per_60deg": se60, "spread": float(np.max(means) - np.min(means)),
            "insensitive": bool(abs(slope60) <= 2 * se60 or abs(slope60) < 0.1), "n": len(x),
            "rule": "insensitive if |slope x 60 deg| <= 2 SE (not significant) or < 0.1 mm (negligible)"}


# =============================================================================== 3. texture


def exp_texture(ctx: Context, seeds: list[int], out: Path) -> dict:
    rotations = [0, 30, 60]
    pipe = ctx.pipe(350.0)
    cases, tiles = [], []
    for tex in TEXTURES:
        for rot in rotations:
            for seed in seeds:
                ph = make_phantom(tex, 200 + seed, 350.0, rotation_deg=rot)
                fr = render(ph, RIG, np.random.default_rng(seed))
                start, end = clicks(fr, np.random.default_rng(77 + 1000 * rot + seed))
                band = band_mask(fr.depth_mm.shape, start, end, pipe.params.profile.cross_half_width_px)
                st = pipe.stereo.process(fr.left, fr.right, region=band)
                loc = pipe.locate(fr.left, fr.right, start, end)
                r = loc.result
                te = target_errors(ph, fr, r.target)
                case = {"texture": tex, "rotation_deg": rot, "seed": seed, "status": r.status, "confidence": r.confidence, "reason": r.reason,
                        "components": {k: round(v, 3) for k, v in r.components.items()},
                        "stereo_band_confidence": st.confidence, "stereo_band_reason": st.reason,
                        **profile_errors(ph, fr, r), "target": te,
                        "wrong_target": bool(r.status == "ok" and te and te["error_3d_mm"] > HIT_MM)}
                case["wrong_if_stereo_band_honoured"] = case["wrong_target"] and st.reason is None
                cases.append(case)
                if seed == seeds[0] and rot in (0, 30):
                    lines = [f"{tex}, rot {rot}: {r.status} (conf {r.confidence:.2f})"]
                    if te:
                        lines.append(f"target {te['error_3d_mm']:.1f} mm from the true line" + ("  WRONG" if case["wrong_target"] else ""))
                    elif r.reason:
                        lines.append(r.reason[:48])
                    tiles.append(caption(overlay(r, loc.left_rectified, fr, scale=1.33), lines))
    rows = []
    for tex in TEXTURES:
        cc = [c for c in cases if c["texture"] == tex]
        ok = [c for c in cc if c["status"] == "ok"]
        tg = [c["target"]["error_3d_mm"] for c in ok]
        wrong = [c for c in ok if c["wrong_target"]]
        reasons = sorted({c["reason"].split(";")[0].split("(")[0].strip() for c in cc if c["reason"]})
        rows.append({"texture": tex, "cases": len(cc), "refused": len(cc) - len(ok), "stereo_band_refused": sum(c["stereo_band_reason"] is not None for c in cc),
                     "in_plane_mm": float(np.mean([c["in_plane_mm_mean"] for c in ok])) if ok else None,
                     "groove_bias_mm": float(np.mean([c["groove_depth_bias_mm"] for c in ok])) if ok else None,
                     "target_mean_mm": float(np.mean(tg)) if tg else None, "target_max_mm": float(np.max(tg)) if tg else None,
                     "wrong_targets": len(wrong), "wrong_conf_max": max((c["confidence"] for c in wrong), default=None),
                     "refused_or_band_refused": sum(c["status"] == "refused" or c["stereo_band_reason"] is not None for c in cc),
                     "wrong_if_stereo_band_honoured": sum(c["wrong_if_stereo_band_honoured"] for c in cc),
                     "wrong_cases": [f"rot {c['rotation_deg']} seed {c['seed']}: {c['target']['error_3d_mm']:.1f} mm, conf {c['confidence']:.2f}" for c in wrong],
                     "reasons": reasons})
    table("3. texture (350 mm, rotations 0/30/60; 'wrong' = status ok with the target > 2 mm from the true line)",
          ["texture", "cases", "refused", "stereo-band refused", "either", "in-plane mm", "groove bias", "target mean", "target max", "wrong", "wrong conf max",
           "wrong if band honoured"],
          [[r["texture"], r["cases"], r["refused"], r["stereo_band_refused"], r["refused_or_band_refused"], r["in_plane_mm"], r["groove_bias_mm"], r["target_mean_mm"],
            r["target_max_mm"], r["wrong_targets"], r["wrong_conf_max"], r["wrong_if_stereo_band_honoured"]] for r in rows])
    print("   refused: DissectionPipeline.locate; stereo-band: StereoPipeline's check on the +-20 px band around the line (locate does not use it); "
          "either: one of the two; 'wrong if band honoured': wrong targets left if locate also refused on the stereo band check", file=sys.stderr)
    for r in rows:
        for w in r["wrong_cases"]:
            print(f"   wrong target, {r['texture']}: {w}", file=sys.stderr)
        if r["reasons"]:
            print(f"   refusals, {r['texture']}: " + "; ".join(r["reasons"]), file=sys.stderr)
    cv2.imwrite(str(out / "fig_textures.png"), montage(tiles, 4, (400, 300)))
    return {"cases": cases, "rows": rows, "figure": "fig_textures.png", "paper": "failure on feature-poor (plain paper) and shiny (liver) surfaces"}


# =============================================================================== 4. 25 targets


def exp_targets(ctx: Context, out: Path) -> dict:
    rotations = [0, 15, 30, 45, 60]
    per_phantom = 5
    pipe = ctx.pipe(350.0)
    targets, tiles = [], []
    for k, rot in enumerate(rotations):
        ph = make_phantom("tissue", 300 + k, 350.0, rotation_deg=rot, dissections=3)
        rng = np.random.default_rng(500 + k)
        recent: list[int] = []
        fr0 = render(ph, RIG, rng)
        start, end = clicks(fr0, rng)  # the surgeon draws the line once per phantom
        for i in range(per_phantom):
            fr = fr0 if i == 0 else render(ph, RIG, rng)
            loc = pipe.locate(fr.left, fr.right, start, end, recent_targets=recent)
            r = loc.result
            te = target_errors(ph, fr, r.target)
            row = {"phantom": k, "rotation_deg": rot, "step": i, "status": r.status, "confidence": r.confidence, "reason": r.reason}
            if te:
                recent.append(int(r.target["group"]))
                row.update(te, group=int(r.target["group"]), hit=te["error_3d_mm"] <= HIT_MM, true_depth_mm=ph.groove_depth_at(te["s_mm"]))
                ph.dissect(ph.segment.point(float(np.clip(te["s_mm"], 0, ph.line_length_mm))), jaw_open_deg=JAW_DEG)
            else:
                row.update(hit=False)
            targets.append(row)
            if i == per_phantom - 1:
                tiles.append(caption(overlay(r, loc.left_rectified, fr, scale=1.33), [f"phantom {k}, rot {rot}, target {i + 1}",
                                     f"{te.get('error_3d_mm', float('nan')):.2f} mm (lat {te.get('lateral_mm', float('nan')):+.2f}, depth {te.get('depth_mm', float('nan')):+.2f})"]))
    got = [t for t in targets if "error_3d_mm" in t]
    e3 = np.array([t["error_3d_mm"] for t in got])
    lat = np.array([t["lateral_mm"] for t in got])
    dep = np.array([t["depth_mm"] for t in got])
    hits = sum(t["hit"] for t in targets)
    summary = {"targets": len(targets), "refused": len(targets) - len(got), "hits_within_2mm": int(hits),
               "mean_3d_mm": float(e3.mean()) if got else None, "std_3d_mm": float(e3.std()) if got else None, "max_3d_mm": float(e3.max()) if got else None,
               "mean_abs_lateral_mm": float(np.abs(lat).mean()) if got else None, "mean_depth_mm": float(dep.mean()) if got else None,
               "mean_abs_depth_mm": float(np.abs(dep).mean()) if got else None,
               "paper": {"hits_of_25": PAPER["hits_of_25"], "max_miss_mm": PAPER["max_miss_mm"], "robot_in_plane_mm": PAPER["robot_in_plane_mm"], "robot_depth_mm": PAPER["robot_depth_mm"],
                         "note": "the paper's hits include the robot's execution error; ours are perception only (the target point vs the true groove bottom)"}}
    table("4. 25 single-dissection targets (tissue, 350 mm; 5 phantoms x 5 successive targets)",
          ["phantom", "rot", "step", "status", "conf", "3-D mm", "lateral mm", "depth mm", "true depth", "hit <=2mm"],
          [[t["phantom"], t["rotation_deg"], t["step"], t["status"], t["confidence"], t.get("error_3d_mm"), t.get("lateral_mm"), t.get("depth_mm"),
            t.get("true_depth_mm"), t["hit"]] for t in targets])
    print(f"   hits {hits}/{len(targets)} within {HIT_MM:g} mm (paper: {PAPER['hits_of_25']}/25, misses <= {PAPER['max_miss_mm']:g} mm); "
          f"3-D error mean {summary['mean_3d_mm']:.2f} mm, max {summary['max_3d_mm']:.2f}; |lateral| {summary['mean_abs_lateral_mm']:.2f} mm "
          f"(paper robot in-plane {PAPER['robot_in_plane_mm']}); depth {summary['mean_depth_mm']:+.2f} mm mean, |depth| {summary['mean_abs_depth_mm']:.2f} "
          f"(paper robot depth {PAPER['robot_depth_mm']})",
          file=sys.stderr)
    c1 = Chart((480, 440), (-3, 3), (-3, 3), "Target error components (mm)", "lateral, in plane (mm)", "depth (target - bottom, mm)")
    c1.circle(0, 0, HIT_MM, (0, 0, 0), "2 mm")
    c1.circle(0, 0, PAPER["max_miss_mm"], (170, 170, 170), "paper max miss 3 mm")
    c1.scatter(lat, dep, PALETTE[0], "ours (25 targets)", "o", 4)
    c2 = Chart((620, 440), (0, len(targets) + 1), (0, max(3.5, float(e3.max()) * 1.1 if got else 3.5)), "3-D target error per target", "target #", "mm")
    c2.bars(range(1, len(targets) + 1), [t.get("error_3d_mm", float("nan")) for t in targets], PALETTE[0],
            colours=[PALETTE[2] if t["hit"] else PALETTE[3] for t in targets])
    c2.hline(HIT_MM, (0, 0, 0), "2 mm tolerance")
    c2.hline(PAPER["max_miss_mm"], (150, 150, 150), "paper max miss")
    top = np.hstack([c1.render("tl"), c2.render("tl")])
    bottom = montage(tiles, 5, (top.shape[1] // 5 - 5, int((top.shape[1] // 5 - 5) * 0.75)))
    w = max(top.shape[1], bottom.shape[1])
    pad = lambda im: np.hstack([im, np.full((im.shape[0], w - im.shape[1], 3), 255, np.uint8)])
    cv2.imwrite(str(out / "fig8_targets.png"), np.vstack([pad(top), pad(bottom)]))
    return {"targets": targets, "summary": summary, "figure": "fig8_targets.png"}


# =============================================================================== 5. real data


def _bg_fill(d: np.ndarray) -> np.ndarray:
    """Middlebury-style hole filling along each row: an invalid run takes the smaller (background)
    of its nearest valid neighbours on the row (the one there is at a row end; 0 for an empty row)."""
    out = d.copy()
    h, w = d.shape
    idx = np.arange(w)
    for y in range(h):
        row = out[y]
        ok = np.isfinite(row)
        if ok.all():
            continue
        if not ok.any():
            row[:] = 0
            continue
        left_i = np.maximum.accumulate(np.where(ok, idx, -1))
        right_i = np.minimum.accumulate(np.where(ok, idx, w)[::-1])[::-1]
        lv = np.where(left_i >= 0, row[np.clip(left_i, 0, w - 1)], np.inf)
        rv = np.where(right_i < w, row[np.clip(right_i, 0, w - 1)], np.inf)
        row[~ok] = np.minimum(lv, rv)[~ok]
    return out


def _timed(fn, repeat=3):
    best, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best.append((time.perf_counter() - t) * 1e3)
    return out, float(np.median(best))


def exp_cones(out: Path) -> dict:
    folder = DATA / "middlebury_cones"
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    left = cv2.imread(str(folder / "cones_left_gray.tif"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(folder / "cones_right_gray.tif"), cv2.IMREAD_GRAYSCALE)
    gt = cv2.imread(str(folder / "cones_disp_left_gt.tif"), cv2.IMREAD_UNCHANGED).astype(np.float32)
    known = gt > 0
    ours, t_ours = _timed(lambda: compute_disparity(left, right, DisparityParams()).disparity)
    plain, t_plain = _timed(lambda: plain_sgbm(left, right, 64))
    rows, maps = [], {}
    for name, d, ms in (("ours (compute_disparity, defaults)", ours, t_ours), ("plain OpenCV SGBM (sample params)", plain, t_plain)):
        matched = known & np.isfinite(d)
        err = np.abs(d - gt)
        filled = _bg_fill(d)
        err_all = np.abs(filled - gt)
        row = {"method": name, "coverage": float(matched.sum() / known.sum()),
               "bad2_all": float(np.mean(~matched[known] | (err[known] > 2.0))), "bad4_all": float(np.mean(~matched[known] | (err[known] > 4.0))),
               "bad2_matched": float(np.mean(err[matched] > 2.0)), "bad4_matched": float(np.mean(err[matched] > 4.0)),
               "mae_matched_px": float(err[matched].mean()), "mae_all_filled_px": float(err_all[known].mean()), "ms": ms}
        rows.append(row)
        maps[name] = (d, np.where(known, np.where(matched, err > 2.0, True), False))
    table("5a. Middlebury Cones (450x375, 64 disparities): ours vs plain OpenCV SGBM, same run",
          ["method", "coverage", "bad-2 all", "bad-4 all", "bad-2 matched", "bad-4 matched", "MAE matched", "MAE all (bg-filled)", "ms"],
          [[r["method"], r["coverage"], r["bad2_all"], r["bad4_all"], r["bad2_matched"], r["bad4_matched"], r["mae_matched_px"], r["mae_all_filled_px"], r["ms"]] for r in rows])
    print("   data README (earlier run, plain SGBM): bad-2.0 22% all, 5% matched, MAE 0.55 px; 'all' counts unmatched GT pixels as bad; "
          "'MAE all' fills holes with the row's background neighbour (Middlebury style)", file=sys.stderr)
    tiles = [caption(colour_map(np.where(known, gt, np.nan), 0, 60), ["ground truth"])]
    for name, (d, _bad) in maps.items():
        tiles.append(caption(colour_map(d, 0, 60), [name.split(" (")[0] + " disparity"]))
    for name, (_d, bad) in maps.items():
        vis = cv2.cvtColor(left, cv2.COLOR_GRAY2BGR) // 2
        vis[bad] = (40, 40, 230)
        tiles.append(caption(vis, [name.split(" (")[0] + ": bad-2 (red)", "incl. unmatched"]))
    tiles.append(caption(cv2.cvtColor(left, cv2.COLOR_GRAY2BGR), ["left image"]))
    cv2.imwrite(str(out / "fig_cones.png"), montage(tiles, 3, (450, 375)))
    return {"rows": rows, "readme_plain_sgbm": {"bad2_all": 0.22, "bad2_matched": 0.05, "mae_px": 0.55}, "figure": "fig_cones.png",
            "plain_sgbm_params": "blockSize 5, numDisparities 64, P1 8*3*25, P2 32*3*25, uniqueness 10, speckle 100/2, disp12MaxDiff 1, preFilterCap 63, mode SGBM"}


# Upstream rectification of the Open-CAS frame (Stereo_SD_d_complete_22_Calibration.txt of
# UCL/scikit-surgerysurfacematch, tests/data/open_cas_tmi/, "RAT" = OpenCV's rational model): the
# 8 distortion coefficients (tests/data keeps only the first 5) and the rectifying homographies,
# which map a RECTIFIED pixel to the undistorted pixel of the original K (undist = H @ rec).
# Used only if that file is not in tests/data/opencas_porcine_stereo/.
_OPENCAS_UPSTREAM = {
    "d_left": [-0.7391278148, 2.9319500923, -0.0009275854, -0.0061899871, -3.8506040573, -0.2972929180, 2.7387373447, -3.8493430614],
    "d_right": [-0.0887468159, 0.9391339421, -0.0020856741, -0.0075175436, -14.8470726013, 0.1753676534, 2.2684221268, -19.3593158722],
    "H_left": [[0.9393039942, 0.0054876450, -30.5864753723], [-0.0418271311, 0.9963799119, -1.0908577442], [-0.0001156561, -0.0000000000, 1.0]],
    "H_right": [[0.9643145800, -0.0017762216, 0.0000018923], [-0.0256799851, 0.9932777882, -2.0], [-0.0000488560, -0.0000298142, 1.0]],
}


def _upstream_model(folder: Path) -> tuple[dict, str]:
    f = folder / "Stereo_SD_d_complete_22_Calibration.txt"
    if f.is_file():
        nums = [float(x) for x in f.read_text().split()[2:]]  # "RAT" "2" then the numbers
        cam = lambda o: nums[o:o + 31]
        left, right = cam(0), cam(31)
        rest = nums[62:]
        hl, hr = rest[-18:-9], rest[-9:]
        return {"d_left": left[11:19], "d_right": right[11:19], "H_left": np.reshape(hl, (3, 3)).tolist(), "H_right": np.reshape(hr, (3, 3)).tolist()}, str(f.relative_to(ROOT))
    return _OPENCAS_UPSTREAM, "embedded copy of upstream Stereo_SD_d_complete_22_Calibration.txt (not in tests/data)"


def _sift_matches(a, b, ratio=0.8):
    sift = cv2.SIFT_create(4000)
    g = lambda im: im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
    ka, da = sift.detectAndCompute(g(a), None)
    kb, db = sift.detectAndCompute(g(b), None)
    if da is None or db is None:
        return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
    good = [m for m, n in cv2.BFMatcher().knnMatch(da, db, k=2) if m.distance < ratio * n.distance]
    return np.float32([ka[m.queryIdx].pt for m in good]), np.float32([kb[m.trainIdx].pt for m in good])


def _row_alignment(pl, pr) -> dict:
    dy = pl[:, 1] - pr[:, 1]
    return {"matches": len(dy), "median_dy_px": float(np.median(dy)), "median_abs_dy_px": float(np.median(np.abs(dy))),
            "mad_dy_px": float(np.median(np.abs(dy - np.median(dy))))}


def _sample_nearest(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    ij = np.round(uv).astype(int)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    out = np.full(len(uv), np.nan, np.float32)
    out[inside] = img[ij[inside, 1], ij[inside, 0]]
    return out


CT_SPLAT_PX = 3
CT_HIDDEN_MM = 1.5


def _ct_visible(uv: np.ndarray, z: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """CT points not hidden by a nearer CT point: each point is splatted as a disk of CT_SPLAT_PX
    (far to near, so the nearest depth wins) and a point deeper than the splat at its own pixel by
    more than CT_HIDDEN_MM is hidden."""
    zbuf = np.full(shape, np.inf, np.float32)
    for i in np.argsort(-z):
        if np.isfinite(uv[i]).all():
            cv2.circle(zbuf, (int(round(uv[i, 0])), int(round(uv[i, 1]))), CT_SPLAT_PX, float(z[i]), -1)
    return z <= _sample_nearest(zbuf, uv) + CT_HIDDEN_MM


def exp_opencas(out: Path) -> dict:
    folder = DATA / "opencas_porcine_stereo"
    rd = lambda n: cv2.imread(str(folder / f"Stereo_SD_d_complete_22_{n}"), cv2.IMREAD_COLOR)
    raw_l, raw_r, rec_l, rec_r = rd("IMG_left.bmp"), rd("IMG_right.bmp"), rd("IMG_REC_left.bmp"), rd("IMG_REC_right.bmp")
    mask_rec = cv2.imread(str(folder / "Stereo_SD_d_complete_22_MASK_REC_eval.png"), cv2.IMREAD_GRAYSCALE) == 0  # eval region is 0
    mask_raw = cv2.imread(str(folder / "Stereo_SD_d_complete_22_MASK_eval_inverted.png"), cv2.IMREAD_GRAYSCALE) > 0  # inverted: 255
    ct = np.loadtxt(folder / "Stereo_SD_d_complete_22_CT_cut.xyz")[:, :3]
    K1, K2 = np.loadtxt(folder / "calib.left.intrinsics.txt"), np.loadtxt(folder / "calib.right.intrinsics.txt")
    d1, d2 = np.loadtxt(folder / "calib.left.distortion.txt"), np.loadtxt(folder / "calib.right.distortion.txt")
    l2r = np.loadtxt(folder / "calib.l2r.txt")
    R, T = l2r[:3, :3], l2r[:3, 3]
    size = (raw_l.shape[1], raw_l.shape[0])
    calib = StereoCalibration.from_arrays(size, K1, d1, K2, d2, R, T)
    rectifier = Rectifier(calib)  # cv2.stereoRectify, CALIB_ZERO_DISPARITY, alpha 0 (as the project does)
    rect = rectifier.rect
    f_rect, b_rect = rect.focal_px, rect.baseline_mm
    z_work = (30.0, 100.0)  # a laparoscope's working range, mm (not the CT's range)
    mn, nd = disparity_range(f_rect, b_rect, *z_work)
    stereo_params = StereoParams(disparity=DisparityParams(min_disparity=mn, num_disparities=nd))
    up, up_source = _upstream_model(folder)
    HL, HR = np.array(up["H_left"]), np.array(up["H_right"])
    dl8, dr8 = np.array(up["d_left"]), np.array(up["d_right"])

    # ---------------- checks: does the upstream REC pair match cv2.stereoRectify of the given files?
    checks = {}
    checks["row_alignment_upstream_rec"] = _row_alignment(*_sift_matches(rec_l, rec_r))
    raw_pl, raw_pr = _sift_matches(raw_l, raw_r)
    own_l = cv2.undistortPoints(raw_pl.reshape(-1, 1, 2), K1, d1, R=rect.R1, P=rect.P1).reshape(-1, 2)
    own_r = cv2.undistortPoints(raw_pr.reshape(-1, 1, 2), K2, d2, R=rect.R2, P=rect.P2).reshape(-1, 2)
    checks["row_alignment_own_rectification_5coef"] = _row_alignment(own_l, own_r)
    up_l = cv2.perspectiveTransform(cv2.undistortPoints(raw_pl.reshape(-1, 1, 2), K1, dl8, P=K1), np.linalg.inv(HL)).reshape(-1, 2)
    up_r = cv2.perspectiveTransform(cv2.undistortPoints(raw_pr.reshape(-1, 1, 2), K2, dr8, P=K2), np.linalg.inv(HR)).reshape(-1, 2)
    checks["row_alignment_upstream_model_on_raw_matches"] = _row_alignment(up_l, up_r)
    # raw -> upstream REC feature positions: predicted by each model vs found
    for cam, raw, rec, K, d5, d8, H, R_, P_ in (("left", raw_l, rec_l, K1, d1, dl8, HL, rect.R1, rect.P1), ("right", raw_r, rec_r, K2, d2, dr8, HR, rect.R2, rect.P2)):
        pa, pb = _sift_matches(raw, rec, 0.75)
        pred_sr = cv2.undistortPoints(pa.reshape(-1, 1, 2), K, d5, R=R_, P=P_).reshape(-1, 2)
        pred_up = cv2.perspectiveTransform(cv2.undistortPoints(pa.reshape(-1, 1, 2), K, d8, P=K), np.linalg.inv(H)).reshape(-1, 2)
        checks[f"raw_to_rec_{cam}"] = {"matches": len(pa),
                                       "stereoRectify_model_median_residual_px": float(np.median(np.linalg.norm(pred_sr - pb, axis=1))),
                                       "upstream_model_median_residual_px": float(np.median(np.linalg.norm(pred_up - pb, axis=1)))}

    # ---------------- the CT points in each variant's left image, and the true depth there
    p_rect = ct @ rect.R1.T  # rectified left camera frame of cv2.stereoRectify
    uv_sr = (p_rect @ rect.P1[:, :3].T)
    uv_sr = uv_sr[:, :2] / uv_sr[:, 2:]
    uv_up = cv2.perspectiveTransform(((ct / ct[:, 2:]) @ K1.T)[:, :2].reshape(-1, 1, 2), np.linalg.inv(HL)).reshape(-1, 2)
    checks["ct_in_rec_eval_mask"] = {"upstream_model": float(np.nanmean(_sample_nearest(mask_rec.astype(np.float32), uv_up))),
                                     "stereoRectify_model": float(np.nanmean(_sample_nearest(mask_rec.astype(np.float32), uv_sr))),
                                     "offset_stereoRectify_vs_upstream_px_median": float(np.median(np.linalg.norm(uv_sr - uv_up, axis=1)))}
    p_right = ct @ R.T + T
    uv_up_r = cv2.perspectiveTransform(((p_right / p_right[:, 2:]) @ K2.T)[:, :2].reshape(-1, 1, 2), np.linalg.inv(HR)).reshape(-1, 2)
    checks["ct_rows_left_minus_right_upstream_model_px"] = float(np.median(uv_up[:, 1] - uv_up_r[:, 1]))
    uv_sr_r = ((ct @ R.T + T) @ rect.R2.T) @ rect.P2[:, :3].T + rect.P2[:, 3]
    checks["ct_rows_left_minus_right_stereoRectify_model_px"] = float(np.median(uv_sr[:, 1] - uv_sr_r[:, 1] / uv_sr_r[:, 2]))
    pr_raw, _ = cv2.projectPoints(ct, np.zeros(3), np.zeros(3), K1, d1)
    checks["ct_in_raw_eval_mask"] = float(np.nanmean(_sample_nearest(mask_raw.astype(np.float32), pr_raw.reshape(-1, 2))))
    mismatch = checks["raw_to_rec_left"]["stereoRectify_model_median_residual_px"] > 1.0 or checks["ct_in_rec_eval_mask"]["offset_stereoRectify_vs_upstream_px_median"] > 1.0

    # ---------------- depth at the CT points
    def z_from_q(disp, uv, Q):
        d = _sample_nearest(disp, uv)
        hom = np.c_[uv, d, np.ones(len(uv))] @ np.asarray(Q).T
        with np.errstate(invalid="ignore", divide="ignore"):
            return hom[:, 2] / hom[:, 3]

    def z_upstream(disp, uv):
        d = _sample_nearest(disp, uv)
        ok = np.isfinite(d)
        z = np.full(len(uv), np.nan)
        if ok.any():
            xl = cv2.perspectiveTransform(uv[ok].reshape(-1, 1, 2), HL).reshape(-1, 2)
            xr = cv2.perspectiveTransform(np.c_[uv[ok, 0] - d[ok], uv[ok, 1]].reshape(-1, 1, 2), HR).reshape(-1, 2)
            nl = cv2.undistortPoints(xl.reshape(-1, 1, 2), K1, None).reshape(-1, 2)  # already undistorted: K^-1 only
            nr = cv2.undistortPoints(xr.reshape(-1, 1, 2), K2, None).reshape(-1, 2)
            X = cv2.triangulatePoints(np.eye(3, 4), np.c_[R, T.reshape(3, 1)], nl.T, nr.T)
            z[ok] = X[2] / X[3]
        return z

    stereo = StereoPipeline(None, stereo_params)
    variants = []
    figs = []

    def evaluate(name, left, right, uv, z_true, z_fn, mask, note):
        res = {"variant": name, "note": note, "sgbm_range_ours": [mn, nd], "points_total": len(z_true)}
        inside_img = np.isfinite(_sample_nearest(np.zeros(left.shape[:2], np.float32), uv))
        in_mask = inside_img & (np.nan_to_num(_sample_nearest(mask.astype(np.float32), uv)) > 0.5)
        visible = in_mask & _ct_visible(uv, z_true, left.shape[:2])
        res["points_in_image"], res["points_in_eval_mask"], res["points_visible_in_mask"] = int(inside_img.sum()), int(in_mask.sum()), int(visible.sum())
        disp_ours, ms_ours = _timed(lambda: stereo.process(left, right).data["disparity"], 1)
        disp_plain, ms_plain = _timed(lambda: plain_sgbm(left, right, 64), 1)
        for method, disp, ms in (("ours", disp_ours, ms_ours), ("plain_sgbm", disp_plain, ms_plain)):
            z = z_fn(disp, uv)
            err = z - z_true
            for region, sel in (("all", inside_img), ("eval_mask", in_mask), ("visible", visible)):
                e = err[sel]
                ok = np.isfinite(e)
                s = abs_stats(e[ok])
                res[f"{method}_{region}"] = {"points_used": int(ok.sum()), "coverage": float(ok.mean()) if sel.any() else None,
                                             "mae_mm": s["mean"], "median_mm": s["median"], "bias_mm": s["bias"], "p95_mm": s["p95"]}
            res[f"{method}_ms"] = ms
        # figure: left image with the CT points coloured by our depth error, the eval mask outline
        vis = left.copy()
        cnts, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(vis, cnts, -1, (255, 255, 0), 1, cv2.LINE_AA)
        e = np.abs(z_fn(disp_ours, uv) - z_true)
        cols = colour_map(e[None, :], 0, 8.0, invalid=(128, 128, 128))[0]
        for (u, v), c in zip(uv[::2], cols[::2]):
            if np.isfinite(u) and np.isfinite(v):
                cv2.circle(vis, (int(round(u)), int(round(v))), 1, tuple(int(x) for x in c), -1)
        o, v = res["ours_eval_mask"], res["ours_visible"]
        figs.append(caption(vis, [name[:60], f"ours: MAE {o['mae_mm'] or float('nan'):.2f} mm eval mask ({o['points_used']} pts),",
                                  f"{v['mae_mm'] or float('nan'):.2f} mm visible CT points ({v['points_used']})", "grey: no disparity"]))
        variants.append(res)

    z_rect = p_rect[:, 2]
    evaluate("A: upstream REC pair + cv2.stereoRectify model of the given files", rec_l, rec_r, uv_sr, z_rect,
             lambda d, uv: z_from_q(d, uv, rect.Q), mask_rec, "mismatched model" if mismatch else "model matches")
    own_l_img, own_r_img = rectifier.rectify(raw_l, raw_r)
    mask_own = rectifier.rectify(mask_raw.astype(np.uint8) * 255, mask_raw.astype(np.uint8) * 255)[0] > 127
    evaluate("B: raw pair rectified by spm Rectifier (given 5-coefficient files)", own_l_img, own_r_img, uv_sr, z_rect,
             lambda d, uv: z_from_q(d, uv, rect.Q), mask_own, "fallback: own rectification")
    evaluate("C: upstream REC pair + upstream model (8-coef rational + homographies)", rec_l, rec_r, uv_up, ct[:, 2],
             z_upstream, mask_rec, f"triangulated through the upstream homographies; source: {up_source}")

    table("5b. Open-CAS porcine frame 22: depth error at the CT points (|Z - Z_CT|, mm; points with a disparity at their pixel)",
          ["variant", "method", "region", "points", "coverage", "MAE", "median", "bias", "p95"],
          [[v["variant"][:2], m, reg, v[f"{m}_{reg}"]["points_used"], v[f"{m}_{reg}"]["coverage"], v[f"{m}_{reg}"]["mae_mm"], v[f"{m}_{reg}"]["median_mm"],
            v[f"{m}_{reg}"]["bias_mm"], v[f"{m}_{reg}"]["p95_mm"]] for v in variants for m in ("ours", "plain_sgbm") for reg in ("all", "eval_mask", "visible")])
    for v in variants:
        print(f"   {v['variant']} ({v['note']}); CT points in image {v['points_in_image']}, in eval mask {v['points_in_eval_mask']}, "
              f"of which visible {v['points_visible_in_mask']}", file=sys.stderr)
    print(f"   'visible' = in the eval mask and not hidden by a nearer CT point (z-buffer of the CT points, {CT_SPLAT_PX} px disks, "
          f"{CT_HIDDEN_MM} mm tolerance): the CT surface includes parts the camera cannot see", file=sys.stderr)
    print(f"   checks: upstream REC rows |dy| median {checks['row_alignment_upstream_rec']['median_abs_dy_px']:.2f} px "
          f"({checks['row_alignment_upstream_rec']['matches']} matches); own 5-coef rectification {checks['row_alignment_own_rectification_5coef']['median_abs_dy_px']:.2f} px; "
          f"raw->REC left residual: stereoRectify model {checks['raw_to_rec_left']['stereoRectify_model_median_residual_px']:.2f} px, "
          f"upstream model {checks['raw_to_rec_left']['upstream_model_median_residual_px']:.2f} px; CT in REC eval mask: stereoRectify model "
          f"{checks['ct_in_rec_eval_mask']['stereoRectify_model']:.0%}, upstream model {checks['ct_in_rec_eval_mask']['upstream_model']:.0%} "
          f"(offset {checks['ct_in_rec_eval_mask']['offset_stereoRectify_vs_upstream_px_median']:.1f} px); "
          f"-> upstream REC {'does NOT match' if mismatch else 'matches'} cv2.stereoRectify of the given files", file=sys.stderr)
    print("   data README (earlier run, plain SGBM after an OpenCV rectification): depth MAE about 4.8 mm", file=sys.stderr)
    bar = colour_bar(288, 0, 8.0, "mm |err|")
    mont = montage(figs, 3, (540, 432))
    bar = cv2.resize(bar, (bar.shape[1], mont.shape[0]))
    cv2.imwrite(str(out / "fig_opencas.png"), np.hstack([mont, bar]))
    return {"variants": variants, "checks": checks, "upstream_rec_matches_stereoRectify": not mismatch, "working_range_mm": list(z_work),
            "readme_plain_sgbm_mae_mm": 4.8, "figure": "fig_opencas.png"}


# =============================================================================== 6. worlds not tuned on


def exp_worlds(seeds: int, renderers: tuple[str, ...], fit: bool, out: Path, first_seed: int = 0, only_split: str | None = None) -> dict:
    """Texture split x renderer x rig x rotation x geometry, ours vs the paper's method (bench/_worlds.py)."""
    import _worlds

    splits = _worlds.texture_splits()
    if only_split is not None:
        splits = {only_split: splits[only_split]}
    grid = _worlds.cases(splits, renderers, seeds, first_seed)
    rows = []
    for i, case in enumerate(grid):
        rows.append(_worlds.run_case(case))
        if (i + 1) % 50 == 0:
            _docs.progress(f"   worlds: {i + 1}/{len(grid)} cases")
    _worlds.print_tables(rows)
    result = {"splits": {k: list(v) for k, v in splits.items()}, "renderers": list(renderers), "rigs": [r.name for r in _worlds.RIGS],
              "cases": rows, "summary": {split: _worlds.summarise([r for r in rows if r["split"] == split]) for split in splits},
              "by": {"/".join(map(str, k)): v for keys in (("split", "renderer"), ("split", "rig"), ("split", "texture"))
                     for k, v in _worlds.group_rows(rows, keys)},
              "reliability": {split: _worlds.reliability([r for r in rows if r["split"] == split]) for split in splits}}
    cv2.imwrite(str(out / "fig_reliability.png"), _fig_reliability(result["reliability"]))
    result["figure"] = "fig_reliability.png"
    if fit:
        result["error_model_fit_on_tune"] = _worlds.fit_error_model(rows)
        print(f"   error model fitted on the tune split: {result['error_model_fit_on_tune']}", file=sys.stderr)
    return result


def _fig_reliability(rel: dict) -> np.ndarray:
    c = Chart((560, 460), (0, 1), (0, 1.02), "Reliability: status-ok targets within 2 mm, by confidence", "confidence", "fraction within 2 mm")
    c.line([0, 1], [0, 1], (150, 150, 150), "ideal", dashed=True)
    for i, (split, r) in enumerate(rel.items()):
        xs = [b["mean_confidence"] for b in r["bins"]]
        ys = [b["hit_fraction"] for b in r["bins"]]
        ece = r["ece"]
        c.line(xs, ys, PALETTE[i], f"{split} (ECE {ece:.3f})" if ece is not None else split, "o")
    return c.render("tl")


# =============================================================================== goals


def goals(res: dict) -> list[dict]:
    g = []

    def add(name, ours, met, paper=None):
        g.append({"goal": name, "ours": ours, "paper": paper, "met": bool(met) if met is not None else None})

    if "depth" in res:
        rows = res["depth"]["rows"]
        for tex in ("checkerboard", "tissue"):
            r = [x for x in rows if x["texture"] == tex and x["distance_mm"] == 350]
            worst = max((x["mean_mm"] for x in r if x["mean_mm"] is not None), default=None)
            add(f"depth error at 350 mm on a textured plane ({tex}), mean <= paper's 4.1 mm", _f(worst, 3), worst is not None and worst <= 4.1, 4.1)
        allr = [x for x in rows if x["texture"] == "checkerboard"]
        worst = max((x["mean_mm"] for x in allr if x["mean_mm"] is not None), default=None)
        add("depth error 250-500 mm on checkerboard, every mean <= 4.1 mm", _f(worst, 3), worst is not None and worst <= 4.1, 4.1)
        plain = [x for x in rows if x["texture"] == "plain"]
        ref = sum(int(x["dissection_refused"].split("/")[0]) for x in plain)
        tot = sum(int(x["dissection_refused"].split("/")[1]) for x in plain)
        add("plain target refused by the dissection finder (all distances, tilts)", f"{ref}/{tot}", ref == tot, "fails on plain paper")
        sref = sum(int(x["stereo_plane_refused"].split("/")[0]) for x in plain)
        add("plain target refused by the stereo check on the plane", f"{sref}/{tot}", sref == tot)
        sref = sum(int(x["stereo_refused"].split("/")[0]) for x in plain)
        add("plain target refused by the stereo check on the line band", f"{sref}/{tot}", sref == tot)
        wrong = sum(x["dissection_wrong_targets"] for x in rows)
        add("planar targets: no wrong target (> 2 mm) with status ok", f"{wrong} of {sum(x['n_frames'] for x in rows)} frames", wrong == 0)
    if "rotation" in res:
        s = res["rotation"]["sensitivity"]["in_plane_mm_mean"]
        add("no measurable rotation sensitivity, in-plane error 0-60 deg", f"slope {s['slope_per_60deg']:+.3f} +- {s['se_per_60deg']:.3f} mm/60deg", s["insensitive"], "insensitive 0-60 deg")
        s = res["rotation"]["sensitivity"]["groove_depth_bias_mm"]
        add("no measurable rotation sensitivity, groove depth error 0-60 deg", f"slope {s['slope_per_60deg']:+.3f} +- {s['se_per_60deg']:.3f} mm/60deg", s["insensitive"])
    if "texture" in res:
        rows = {r["texture"]: r for r in res["texture"]["rows"]}
        p = rows.get("plain")
        if p:
            add("every feature-poor (plain) case refused", f"{p['refused']}/{p['cases']}", p["refused"] == p["cases"], "fails on plain paper")
        wrong = sum(r["wrong_targets"] for r in rows.values())
        total = sum(r["cases"] for r in rows.values())
        add("never a wrong target (> 2 mm) reported with status ok, all textures", f"{wrong} of {total} cases", wrong == 0)
        s = rows.get("specular")
        if s:
            add("shiny (specular) surface: refused or correct", f"{s['refused']} refused, {s['wrong_targets']} wrong of {s['cases']}", s["wrong_targets"] == 0, "fails on liver")
    if "targets" in res:
        s = res["targets"]["summary"]
        add("target error mean < 1 mm at 350 mm", _f(s["mean_3d_mm"], 3), s["mean_3d_mm"] is not None and s["mean_3d_mm"] < 1.0)
        add(">= 24 of 25 targets within 2 mm", f"{s['hits_within_2mm']}/{s['targets']}", s["hits_within_2mm"] >= 24, "21/25")
    if "cones" in res:
        o, p = res["cones"]["rows"]
        add("Cones bad-2.0 (all GT pixels) not worse than plain SGBM", f"{o['bad2_all']:.3f} vs {p['bad2_all']:.3f}", o["bad2_all"] <= p["bad2_all"])
        add("Cones MAE (matched) not worse than plain SGBM", f"{o['mae_matched_px']:.3f} vs {p['mae_matched_px']:.3f} px", o["mae_matched_px"] <= p["mae_matched_px"])
    if "opencas" in res:
        for v in res["opencas"]["variants"]:
            o, p = v["ours_visible"], v["plain_sgbm_visible"]
            if o["mae_mm"] is not None and p["mae_mm"] is not None and not v["variant"].startswith("A"):
                add(f"Open-CAS {v['variant'][:1]}: depth MAE at visible CT points not worse than plain SGBM",
                    f"{o['mae_mm']:.2f} vs {p['mae_mm']:.2f} mm", o["mae_mm"] <= p["mae_mm"], "README: ~4.8 mm (plain SGBM)")
    return g


# =============================================================================== main


EXPERIMENTS = ("depth", "rotation", "texture", "targets", "cones", "opencas", "worlds")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Accuracy of stereo depth and the dissection-profile finder against ground truth (Elek et al. 2017 experiments).")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "accuracy", help="folder for the PNG figures (default: %(default)s)")
    ap.add_argument("--quick", action="store_true", help="fewer seeds per condition")
    ap.add_argument("--only", default=",".join(EXPERIMENTS), help="comma-separated experiments (default: all: %(default)s)")
    ap.add_argument("--depth-margin-mm", type=float, default=25.0, help="expected depth range = distance +- this, sets the SGBM range (default: %(default)s)")
    ap.add_argument("--json-only", action="store_true", help="no tables on stderr")
    ap.add_argument("--world-seeds", type=int, default=None, help="worlds: seeds per texture, renderer, rig and rotation (default 1: 198 cases, about 8 min here)")
    ap.add_argument("--renderers", default="raycast,pybullet", help="worlds: renderers (default: %(default)s)")
    ap.add_argument("--world-first-seed", type=int, default=0, help="worlds: the first seed (cases never run before: phantoms, crops and clicks no one has looked at)")
    ap.add_argument("--world-split", choices=("tune", "held_out"), help="worlds: one texture split only")
    ap.add_argument("--fit-error-model", action="store_true", help="worlds: fit the expected-error weights on the tune split and print them")
    _docs.add_docs_arguments(ap)
    argv = sys.argv[1:] if argv is None else argv
    args = ap.parse_args(argv)
    only = [x.strip() for x in args.only.split(",") if x.strip()]
    bad = [x for x in only if x not in EXPERIMENTS]
    if bad:
        ap.error(f"unknown experiment(s) {bad}; choose from {', '.join(EXPERIMENTS)}")
    if args.json_only:
        sys.stderr = open(os.devnull, "w")  # for the life of the process
    args.out.mkdir(parents=True, exist_ok=True)
    ctx = Context(args.depth_margin_mm)
    seeds_depth = [1] if args.quick else [1, 2, 3]
    seeds_rot = [1, 2] if args.quick else [1, 2, 3, 4]
    seeds_tex = [1] if args.quick else [1, 2]
    t_all, cpu_all = time.perf_counter(), time.process_time()
    results, timings = {}, {}
    runners = {
        "depth": lambda: exp_depth(ctx, seeds_depth, args.out),
        "rotation": lambda: exp_rotation(ctx, seeds_rot, args.out),
        "texture": lambda: exp_texture(ctx, seeds_tex, args.out),
        "targets": lambda: exp_targets(ctx, args.out),
        "cones": lambda: exp_cones(args.out),
        "opencas": lambda: exp_opencas(args.out),
        "worlds": lambda: exp_worlds(args.world_seeds or 1, tuple(x.strip() for x in args.renderers.split(",") if x.strip()),
                                     args.fit_error_model, args.out, args.world_first_seed, args.world_split),
    }
    with _docs.BenchSection("accuracy", "accuracy.py", argv, args.docs, enabled=not (args.json_only or args.no_docs)):
        for name in EXPERIMENTS:
            if name in only:
                t = time.perf_counter()
                results[name] = runners[name]()
                timings[name] = round(time.perf_counter() - t, 2)
        gl = goals(results)
        table("goals", ["goal", "ours", "paper", "met"], [[x["goal"], x["ours"], x["paper"], "met" if x["met"] else "MISSED"] for x in gl])
        total, cpu = time.perf_counter() - t_all, time.process_time() - cpu_all
        print(f"\nruntime {total:.1f} s wall, {cpu:.1f} s CPU ({', '.join(f'{k} {v:.1f} s' for k, v in timings.items())}); figures in {args.out}", file=sys.stderr)
        sys.stderr.flush()
    report = {
        "benchmark": "accuracy vs ground truth (Elek et al. 2017 experiments)",
        "quick": args.quick,
        "rig": {"image_size_px": list(SIZE), "focal_px": F_PX, "baseline_mm": B_MM, "noise_sigma": RIG.noise_sigma},
        "depth_margin_mm": args.depth_margin_mm,
        "click_perturbation_px": CLICK_PX,
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__, "cpus": os.cpu_count(), "cv2_threads": cv2.getNumThreads()},
        "results": results,
        "goals": gl,
        "runtime_s": round(total, 2),
        "cpu_s": round(cpu, 2),
        "runtime_per_experiment_s": timings,
        "figures_dir": str(args.out),
    }
    print(json.dumps(rounded(report), indent=2, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
