"""Worlds the dissection finder was not tuned on: experiment ``worlds`` of ``bench/accuracy.py``.

Every case is one stereo pair with ground truth, drawn from a grid of
- texture, with its split: TUNE (procedural textures and the photographs the finder may be tuned
  on) or HELD_OUT (photographs only this benchmark sees; every change is judged there);
- renderer: the project's ray caster, or PyBullet's TinyRenderer (different rasterisation and lighting);
- rig: the paper's (640x480, 50 mm baseline; f 650 px at 350 mm, f 1200 px at 250/350/500 mm) and a
  stereo laparoscope's (1280x1024, 4.5 mm baseline, f 1100 px, 60-140 mm);
- rotation 0/30/60 deg about the viewing axis, and a geometry: the ideal groove, an asymmetric one,
  a gently curved line; the surgeon's clicks up to 5 px off the true ends.
On each, the finder (DissectionPipeline.locate, the SGBM range from the expected depth range as the
README advises) and the paper's method read directly (bench/_paper_method.py, same images, same
range) are scored against the true groove bottom.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np
from _common import point_to_polyline, table
from _paper_method import paper_profile

from spm.perception.calibration import StereoCalibration
from spm.perception.params import DisparityParams, StereoParams
from spm_builtins.backends.phantom import Phantom, StereoRigParams, render
from spm_builtins.backends.phantom.rig import LAPAROSCOPE_RIG, PAPER_RIG_650, PAPER_RIG_1200
from spm_builtins.backends.phantom.worlds import phantom_for_rig
from spm_builtins.subtasks.blunt_dissection.perception import DissectionPerceptionParams
from spm_builtins.subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams, DissectionPipeline, disparity_range
from spm_builtins.subtasks.blunt_dissection.uncertainty import ErrorModel

HIT_MM = ErrorModel().hit_radius_mm
FAR_MM = 3.0
CLICK_PX = 5.0
JAW_DEG = 40.0
CONFIDENCE_BINS = (0.0, 0.5, 0.7, 0.8, 0.9, 0.95, 0.99, 1.0001)


@dataclass(frozen=True)
class Rig:
    name: str
    params: StereoRigParams
    distances_mm: tuple[float, ...]
    depth_margin_mm: float
    """The expected depth range the user gives: distance +- this."""
    window_mm: float | None = None
    """The cross window's half-width in mm at the working distance, for a rig whose pixels per mm
    are far from the paper's (the user sets ``profile.cross_half_width_px`` for it; the paper's
    method gets the same window); None: the paper's +-20 px."""


RIGS = (
    Rig("paper f650", PAPER_RIG_650.model_copy(update={"light_at": "left_camera", "light_falloff": "inverse_square"}), (350.0,), 25.0),
    Rig("paper f1200", PAPER_RIG_1200, (300.0, 400.0, 500.0), 25.0),
    Rig("laparoscope", LAPAROSCOPE_RIG.model_copy(update={"noise_sigma": 2.0}), (60.0, 100.0, 140.0), 20.0, window_mm=8.0),
)
ROTATIONS = (0.0, 30.0, 60.0)
GEOMETRIES = ("ideal", "asymmetric", "curved")


def texture_splits() -> dict[str, tuple[str, ...]]:
    """{"tune": (...), "held_out": (...)} from spm_builtins.backends.phantom.photos."""
    from spm_builtins.backends.phantom.photos import HELD_OUT_TEXTURES, TUNE_TEXTURES

    return {"tune": tuple(TUNE_TEXTURES), "held_out": tuple(HELD_OUT_TEXTURES)}


@dataclass(frozen=True)
class Case:
    texture: str
    split: str
    renderer: str
    rig: str
    distance_mm: float
    rotation_deg: float
    geometry: str
    seed: int


def cases(splits: dict[str, tuple[str, ...]], renderers: tuple[str, ...], seeds: int, first_seed: int = 0) -> list[Case]:
    """The grid; distance and geometry cycle with the seed so each rig sees each of them."""
    out = []
    for split, textures in splits.items():
        for t, tex in enumerate(textures):
            for j, renderer in enumerate(renderers):
                for r, rig in enumerate(RIGS):
                    for k, rot in enumerate(ROTATIONS):
                        for seed in range(first_seed, first_seed + seeds):
                            i = k + len(ROTATIONS) * seed
                            geometry = GEOMETRIES[(i + r + j + t) % len(GEOMETRIES)]  # tied neither to the rotation
                            distance = rig.distances_mm[(i + 2 * t + j) % len(rig.distances_mm)]  # nor to each other
                            out.append(Case(tex, split, renderer, rig.name, distance, rot,
                                            geometry, 1000 * seed + 17 * k + hash_texture(tex)))
    return out


def hash_texture(name: str) -> int:
    return sum(ord(c) * (i + 1) for i, c in enumerate(name)) % 997


def rig_by_name(name: str) -> Rig:
    return next(r for r in RIGS if r.name == name)


def phantom_for(case: Case) -> Phantom:
    rig = rig_by_name(case.rig)
    extra = geometry_params(case.geometry, np.random.default_rng(case.seed + 5))
    fields = dict(texture=case.texture, rotation_deg=case.rotation_deg, seed=case.seed)
    if "line" in extra:  # the bend as a fraction of the fitted line's chord
        straight = phantom_for_rig(rig.params, case.distance_mm, **fields)
        chord = math.dist(straight.line.start_mm, straight.line.end_mm)
        extra = {"line": {"bend_mm": round(extra["line"]["bend_mm"] * chord, 2)}}
    ph = Phantom(phantom_for_rig(rig.params, case.distance_mm, **fields, **extra))
    rng = np.random.default_rng(case.seed + 11)
    for s in rng.uniform(0.1, 0.9, 4) * ph.line_length_mm:
        ph.dissect(ph.segment.point(s), jaw_open_deg=JAW_DEG)
    return ph


def geometry_params(geometry: str, rng: np.random.Generator) -> dict:
    """PhantomParams fields of a geometry variant: an asymmetric groove, or a line bent into an arc
    whose sagitta is 4-8 % of the line's length (given as a fraction: the bench scales it)."""
    if geometry == "asymmetric":
        return {"groove_asymmetry": float(rng.uniform(0.35, 0.6) * rng.choice([-1, 1]))}
    if geometry == "curved":
        return {"line": {"bend_mm": float(rng.uniform(0.04, 0.08) * rng.choice([-1, 1]))}}
    return {}


def render_case(case: Case, ph: Phantom):
    rig = rig_by_name(case.rig).params
    rng = np.random.default_rng(case.seed)
    if case.renderer == "pybullet":
        from spm_builtins.backends.pybullet.phantom_render import render_pybullet

        return render_pybullet(ph, rig, rng)
    return render(ph, rig, rng)


def clicks(frame, size: tuple[int, int], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The true ends moved by up to CLICK_PX in a uniformly random direction."""
    w, h = size
    out = []
    for end in (frame.line_px[0], frame.line_px[-1]):
        a, r = rng.uniform(0, 2 * math.pi), CLICK_PX * math.sqrt(rng.uniform(0, 1))
        out.append(np.clip(end + r * np.array([math.cos(a), math.sin(a)]), [0, 0], [w - 1, h - 1]))
    return out[0], out[1]


def lateral_errors_mm(ph: Phantom, points_mm: np.ndarray) -> np.ndarray:
    """|offset| from the true line in the phantom plane (mm) of profile points between the line's
    true ends (points beyond them are not on any part of the line to compare with)."""
    ok = np.isfinite(points_mm).all(axis=1)
    out = []
    for p in points_mm[ok]:
        s, r = ph.line_position(p)
        if 0.0 <= s <= ph.line_length_mm:
            out.append(abs(r))
    return np.asarray(out, float)


def run_case(case: Case) -> dict:
    rig = rig_by_name(case.rig)
    ph = phantom_for(case)
    t0 = time.perf_counter()
    fr = render_case(case, ph)
    render_ms = (time.perf_counter() - t0) * 1e3
    size = (int(rig.params.image_size_px[0]), int(rig.params.image_size_px[1]))
    f, b = rig.params.focal_px, rig.params.baseline_mm
    lo, num = disparity_range(f, b, case.distance_mm - rig.depth_margin_mm, case.distance_mm + rig.depth_margin_mm)
    window_px = 20 if rig.window_mm is None else int(round(rig.window_mm * f / case.distance_mm))
    profile = {} if rig.window_mm is None else {"cross_half_width_px": window_px}
    params = BluntDissectionPerceptionParams(stereo=StereoParams(disparity=DisparityParams(min_disparity=lo, num_disparities=num)),
                                             profile=DissectionPerceptionParams(**profile))
    pipe = DissectionPipeline(StereoCalibration.rectified_pinhole(size, f, b), params, rectify=False)
    start, end = clicks(fr, size, np.random.default_rng(case.seed + 3))
    t0 = time.perf_counter()
    r = pipe.locate(fr.left, fr.right, start, end).result
    locate_ms = (time.perf_counter() - t0) * 1e3
    paper = paper_profile(fr.left, fr.right, fr.Q, start, end, lo, num, half_window_px=window_px)
    ours_lat = lateral_errors_mm(ph, r.profile_mm) if r.status == "ok" else np.zeros(0)
    paper_lat = lateral_errors_mm(ph, paper["profile_mm"])
    row = {**asdict(case), "status": r.status, "confidence": r.confidence, "reason": r.reason,
           "render_ms": render_ms, "locate_ms": locate_ms,
           "profile_mm_mean": _mean(ours_lat), "profile_mm_p95": _p95(ours_lat),
           "paper_profile_mm_mean": _mean(paper_lat), "paper_profile_mm_p95": _p95(paper_lat)}
    if r.target is not None:
        t = np.asarray(r.target["mm"], float)
        row["target_mm"] = float(point_to_polyline(t[None], fr.line_mm)[0])
        s, lateral = ph.line_position(t)
        row["target_lateral_mm"] = lateral
        row["target_depth_error_mm"] = float(ph.pose.to_plane(t)[2] - ph.groove_depth_at(float(np.clip(s, 0.0, ph.line_length_mm))))
        row["target_beyond_ends_mm"] = float(max(-s, s - ph.line_length_mm, 0.0))
        row["expected_error_mm"] = r.target.get("expected_error_mm")
        row["expected_error"] = r.target.get("expected_error")
    return row


def _mean(a: np.ndarray) -> float | None:
    return float(a.mean()) if a.size else None


def _p95(a: np.ndarray) -> float | None:
    return float(np.percentile(a, 95)) if a.size else None


# ----------------------------------------------------------------------------- summaries


def reliability(rows: list[dict]) -> dict:
    """Status-ok targets binned by confidence: the fraction within HIT_MM in each bin against the
    mean confidence there, and the expected calibration error (bin-weighted mean |gap|)."""
    ok = [r for r in rows if r["status"] == "ok" and "target_mm" in r]
    bins, ece = [], 0.0
    for lo, hi in zip(CONFIDENCE_BINS[:-1], CONFIDENCE_BINS[1:]):
        sel = [r for r in ok if lo <= r["confidence"] < hi]
        if not sel:
            continue
        conf = float(np.mean([r["confidence"] for r in sel]))
        hit = float(np.mean([r["target_mm"] <= HIT_MM for r in sel]))
        bins.append({"bin": [lo, min(hi, 1.0)], "n": len(sel), "mean_confidence": conf, "hit_fraction": hit})
        ece += len(sel) / max(len(ok), 1) * abs(conf - hit)
    return {"bins": bins, "ece": ece if ok else None, "ok_targets": len(ok)}


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["status"] == "ok" and "target_mm" in r]
    err = np.array([r["target_mm"] for r in ok])
    both = [r for r in ok if r["profile_mm_mean"] is not None and r["paper_profile_mm_mean"] is not None]
    return {
        "cases": len(rows), "ok": len(ok), "refused": len(rows) - len(ok),
        "profile_mm_mean": _mean(np.array([r["profile_mm_mean"] for r in both])),
        "paper_profile_mm_mean": _mean(np.array([r["paper_profile_mm_mean"] for r in both])),
        "target_mm_mean": _mean(err), "target_mm_p95": _p95(err), "target_mm_max": float(err.max()) if err.size else None,
        "ok_within_2mm": float(np.mean(err <= HIT_MM)) if err.size else None,
        "ok_beyond_3mm": int(np.sum(err > FAR_MM)),
    }


def group_rows(rows: list[dict], keys: tuple[str, ...]) -> list[tuple[tuple, dict]]:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    return [(k, summarise(v)) for k, v in groups.items()]


def print_tables(rows: list[dict]) -> None:
    cols = ["cases", "ok", "ours profile mm", "paper profile mm", "target mean", "p95", "max", "ok <=2mm", "ok >3mm"]
    fmt = lambda s: [s["cases"], s["ok"], s["profile_mm_mean"], s["paper_profile_mm_mean"], s["target_mm_mean"], s["target_mm_p95"],
                     s["target_mm_max"], s["ok_within_2mm"], s["ok_beyond_3mm"]]
    for keys in (("split",), ("split", "renderer"), ("split", "rig"), ("split", "texture"), ("split", "rotation_deg"), ("split", "geometry")):
        table(f"worlds by {' / '.join(keys)} (profile: mean |lateral| mm of the profile vs the true line; target: 3-D mm to the true groove bottom, status ok)",
              list(keys) + cols, [list(k) + fmt(s) for k, s in group_rows(rows, keys)])
    for split in ("tune", "held_out"):
        rel = reliability([r for r in rows if r["split"] == split])
        table(f"reliability, {split} (status-ok targets by confidence: fraction within {HIT_MM:g} mm); ECE {rel['ece'] if rel['ece'] is None else round(rel['ece'], 3)}",
              ["confidence bin", "n", "mean confidence", "within 2 mm"], [[f"{b['bin'][0]:.2f}-{b['bin'][1]:.2f}", b["n"], b["mean_confidence"], b["hit_fraction"]] for b in rel["bins"]])
    bad = sorted((r for r in rows if r["status"] == "ok" and r.get("target_mm", 0) > HIT_MM), key=lambda r: -r["target_mm"])
    for r in bad[:15]:
        print(f"   status ok, target {r['target_mm']:.2f} mm off (expected {r.get('expected_error_mm')}, conf {r['confidence']:.2f}): "
              f"{r['split']} {r['texture']} {r['renderer']} {r['rig']} {r['distance_mm']:g} mm rot {r['rotation_deg']:g} {r['geometry']} seed {r['seed']}", file=sys.stderr)


def fit_error_model(rows: list[dict]) -> dict:
    """Least-squares weights of the expected-error model on TUNE cases: target_mm^2 ~ a^2 D^2 +
    b^2 L^2 + c^2, with D and L the model's depth and lateral terms at unit weight."""
    from spm_builtins.subtasks.blunt_dissection.uncertainty import ErrorModel

    m = ErrorModel()
    use = [r for r in rows if r["split"] == "tune" and r.get("expected_error") and r["expected_error"].get("depth_mm") is not None]
    if len(use) < 10:
        return {"n": len(use)}
    D = np.array([r["expected_error"]["depth_mm"] / max(m.depth_weight, 1e-9) for r in use])
    L = np.array([(r["expected_error"]["lateral_mm"] or 0.0) / max(m.lateral_weight, 1e-9) for r in use])
    y = np.array([r["target_mm"] for r in use]) ** 2
    A = np.column_stack([D**2, L**2, np.ones_like(D)])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    coef = np.maximum(coef, 0.0)
    return {"n": len(use), "depth_weight": math.sqrt(coef[0]), "lateral_weight": math.sqrt(coef[1]), "floor_mm": math.sqrt(coef[2])}
