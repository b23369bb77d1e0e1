"""The Calot-triangle scenario (workflows/cholecystectomy.yaml) on the dry-run backend over
randomised phantoms: does the closed loop expose the duct, how close to the true line does every
single dissection land, and how long does one scenario take?

What it measures
    N scenarios (default 36; ``--quick`` 6). Scenario i has the texture tissue, kraft,
    checkerboard, or one of the held-out photographs porcine_opencas, grass, retina (in turn), a rotation in [0, 60) deg and a distance in [300, 450) mm drawn by
    stratified sampling (a Latin hypercube: every 1/N-th of each range is used once) and its own
    phantom and engine seed. Each variant is the workflow's YAML text with

    * ``setup.scene.phantom``: ``rotation_deg``, ``distance_mm``, ``texture``, ``seed`` replaced;
    * the blunt-dissection ``line.start_px`` / ``end_px`` where the surgeon would click for that
      phantom: the true line ends projected into the left image (``render(...).line_px[0]`` and
      ``[-1]``), plus uniform +-3 px click noise, rounded to whole pixels;
    * ``depth_range_mm`` = [d - 60, d + 70] around the distance d;
    * the arm mounts (``setup.scene.arms``) shifted along the camera z with the distance, by
      d - 350 mm (psm1 at z = d - 120 mm, psm2 at z = d - 110 mm, as in the workflow at 350 mm): with
      the workflow's fixed mounts psm1's RCM is 120 mm in front of the phantom at 350 mm, but
      220+ mm at 450 mm, beyond its workspace (insertion <= 200 mm). ``--fixed-mounts`` keeps the
      workflow's mounts, to show that.

    The variant is written to a temporary folder (with workflows/lib, which it ``use``s), validated
    (``validate_file``) and run in this process with the Engine API (``Engine(wf, out, seed).run()``).

    Per scenario: success (the blunt_dissection subtask succeeded and the run's exit code is 0),
    its status and reason, the iterations to exposure, the wall time (validate, run, total), the
    true exposure at the end (``phantom.exposure_fraction(5.0)``: the duct lies 5 mm deep; and at
    the subtask's ``target_depth_mm``), and for each dissection psm1 made (``backend.dissections``,
    each jaw opening the phantom counted), from ``tip_camera_mm``:
      - ``offset_mm``   |offset| of ``phantom.line_position(tip)``: the in-plane distance of the tip,
                        projected along the phantom normal, from the line (infinite);
      - ``line_mm``     the in-plane distance to the nearest point of the line *segment* (= offset
                        unless the tip projects beyond an end); the 2 mm goal is on this;
      - ``d3_end_mm``   3-D distance to the nearest of ``phantom.line_points()`` after the run;
      - ``d3_mm``       3-D distance to the nearest line point (the groove bottom) as it was when the
                        jaws opened (the line points are snapshot at psm1's jaw-open command);
      - ``below_surface_mm`` how deep under the groove surface the jaws opened (the 3-D distances
                        are dominated by it: the jaws open ~2.5 mm inside the groove by design).
    Also, as evidence for a missed goal: the measured groove depth at every profile point of every
    perception against the true depth there (``depth_bias_*_mm`` = measured - true, mean over the
    profile; first and last perception), the perceived exposure of the last perception, whether
    the duct is truly exposed (true depth >= 5 mm along >= ``exposed_fraction`` of the line), and
    the CPU time of the run (``run_cpu_s``; wall time also counts other load on the machine).

    Goals (printed met/missed): >= 98 % of scenarios expose the target; every single dissection
    within 2 mm of the true line (the paper: 21 of 25 on the profile, misses <= 3 mm); < 10 s per
    scenario (validate + run, wall clock).

Moving scene (``--moving``)
    The tissue drifts between captures (``setup.scene.phantom.motion``): scenario i shifts by
    ``MOTION_SHIFT_MM`` per capture in a direction drawn for it (in the image plane, camera x/y)
    and turns by a per-capture angle drawn in +-``MOTION_TURN_DEG``, from the second capture to
    capture ``MOTION_UNTIL_CAPTURE`` (then it rests: a drift of ~9 mm and up to ~5 deg in all).
    Each scenario runs twice on the same motion:

    * ``tracking on``: ``line: operator``: an in-process operator (the console's
      :class:`~spm.console.operator.Operator`, no browser) clicks the true line ends in the frame
      it is shown (+ the same click noise) when asked; between iterations the subtask tracks the
      line by optical flow and asks again when the track is lost (``remarks`` counts those);
    * ``tracking off``: the line's pixels fixed in the workflow as clicked on the first frame; the
      profile is read there while the tissue moves away.

    With an operator the moves are waited on in 20 ms slices (the stop may interrupt them): the
    tracking-on runs pay that in CPU time. Dissection errors are taken in the phantom's own plane
    at the time of each dissection (``tip_plane_mm``), so they are exact under motion.

How to run
    .venv/bin/python bench/scenario.py               # 36 scenarios: table on stderr, JSON on stdout
    .venv/bin/python bench/scenario.py --moving -n 6 # the moving scene, tracking on and off
    .venv/bin/python bench/scenario.py --quick       # 6 scenarios
    .venv/bin/python bench/scenario.py --json-only   # JSON only
    .venv/bin/python bench/scenario.py --held-out-only --seed 31337 -n 18   # only the held-out photographs, a new draw
    .venv/bin/python bench/scenario.py -n 12 --seed 3 --keep /tmp/records --fixed-mounts
    .venv/bin/python bench/scenario.py --param timeout_s=1500 --only 0,1,11   # an experiment

The exit code is 0 whether or not the goals are met (a benchmark, not a test).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common

ROOT = Path(__file__).resolve().parent.parent
WORKFLOW = ROOT / "workflows" / "cholecystectomy.yaml"
GOAL_FALSE_SUCCESS = 0.01
TEXTURES = ("tissue", "kraft", "checkerboard", "photo:porcine_opencas", "photo:grass", "photo:retina")
"""Procedural textures and three real photographs the finder is never tuned on (spm_builtins.backends.phantom.photos.HELD_OUT_TEXTURES)."""
ROTATION_DEG = (0.0, 60.0)
DISTANCE_MM = (300.0, 450.0)
CLICK_NOISE_PX = 3.0
DEPTH_MARGIN_MM = (60.0, 70.0)
DUCT_DEPTH_MM = 5.0
REF_DISTANCE_MM = 350.0
"""The distance the workflow's arm mounts are set up for."""
GOAL_SUCCESS = 0.98
GOAL_LINE_MM = 2.0
GOAL_WALL_S = 10.0
MOTION_SHIFT_MM = 0.8
"""The moving scene's shift per capture (mm, camera x/y plane; its direction drawn per scenario)."""
MOTION_TURN_DEG = 0.4
"""Bound of the moving scene's turn per capture (deg, drawn per scenario in +-this)."""
MOTION_UNTIL_CAPTURE = 12
"""The last capture before which the scene moves (11 moves: 8.8 mm and up to 4.4 deg in all)."""


# ----------------------------------------------------------------------------- variants


def dissection_subtask(doc: dict) -> dict:
    for phase in doc["procedure"]["phases"]:
        for sub in phase["subtasks"]:
            if sub.get("type") == "blunt_dissection":
                return sub
    raise SystemExit(f"{WORKFLOW}: no blunt_dissection subtask")


def draw_scenarios(n: int, seed: int, textures: tuple[str, ...] = TEXTURES) -> list[dict]:
    """Stratified rotation and distance (each range cut in n strata, each used once), ``textures`` in turn."""
    rng = np.random.default_rng(seed)
    rot = (rng.permutation(n) + rng.random(n)) / n
    dist = (rng.permutation(n) + rng.random(n)) / n
    out = []
    for i in range(n):
        out.append(
            {
                "index": i,
                "texture": textures[i % len(textures)],
                "rotation_deg": round(float(ROTATION_DEG[0] + rot[i] * (ROTATION_DEG[1] - ROTATION_DEG[0])), 1),
                "distance_mm": round(float(DISTANCE_MM[0] + dist[i] * (DISTANCE_MM[1] - DISTANCE_MM[0])), 1),
                "phantom_seed": int(rng.integers(1, 10_000)),
                "engine_seed": int(rng.integers(1, 10_000)),
                "click_noise_px": rng.uniform(-CLICK_NOISE_PX, CLICK_NOISE_PX, (2, 2)).tolist(),
            }
        )
    return out


def draw_motions(scenarios: list[dict], seed: int) -> None:
    """Give each scenario its scene motion (``sc["motion"]``: a ``setup.scene.phantom.motion``),
    from a generator of its own, so the static draw stays what it was."""
    rng = np.random.default_rng([seed, 1])
    for sc in scenarios:
        heading = rng.uniform(0.0, 2.0 * math.pi)
        shift = [round(MOTION_SHIFT_MM * math.cos(heading), 3), round(MOTION_SHIFT_MM * math.sin(heading), 3), 0.0]
        sc["motion"] = {"shift_mm": shift, "turn_deg": round(float(rng.uniform(-MOTION_TURN_DEG, MOTION_TURN_DEG)), 3), "from_capture": 2, "until_capture": MOTION_UNTIL_CAPTURE}


def true_line_px(phantom_params: dict, camera: dict) -> tuple[np.ndarray, np.ndarray]:
    """The true line's end points in the left image of the phantom as the run will first see it."""
    from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, render

    phantom = Phantom(PhantomParams.model_validate(phantom_params))
    rig = StereoRigParams(image_size_px=list(camera["image_size_px"]), focal_px=camera["focal_px"], baseline_mm=camera["baseline_mm"])
    frame = render(phantom, rig)
    return frame.line_px[0], frame.line_px[-1]


def set_param(params: dict, dotted: str, value) -> None:
    """``params["a"]["b"] = value`` for ``dotted`` = ``a.b`` (creating the mappings on the way)."""
    *path, last = dotted.split(".")
    for key in path:
        params = params.setdefault(key, {})
    params[last] = value


def make_variant(base: dict, sc: dict, fixed_mounts: bool, overrides: dict | None = None, mode: str = "static") -> tuple[dict, dict]:
    """The workflow document for scenario ``sc`` and what was set in it. ``mode``: ``static``,
    or the moving scene with ``tracking on`` (``line: operator``) or ``tracking off``."""
    doc = json.loads(json.dumps(base))  # a deep copy of plain data
    scene = doc["setup"]["scene"]
    scene["phantom"].update(texture=sc["texture"], rotation_deg=sc["rotation_deg"], distance_mm=sc["distance_mm"], seed=sc["phantom_seed"])
    d = sc["distance_mm"]
    shift = 0.0 if fixed_mounts else d - REF_DISTANCE_MM
    for mount in scene["arms"].values():
        mount["position_mm"][2] = round(mount["position_mm"][2] + shift, 3)
    sub = dissection_subtask(doc)
    camera = doc["setup"]["cameras"][sub["params"].get("camera", "stereo")]
    start, end = true_line_px(scene["phantom"], camera)
    noise = np.asarray(sc["click_noise_px"])
    clicks = [np.round(start + noise[0]).tolist(), np.round(end + noise[1]).tolist()]
    sub["params"]["line"] = {"start_px": clicks[0], "end_px": clicks[1]}
    if mode != "static":
        scene["phantom"]["motion"] = sc["motion"]  # the first capture sees it unmoved: the clicks above hold for it
    if mode == "tracking on":
        sub["params"]["line"] = "operator"
    sub["params"]["depth_range_mm"] = [d - DEPTH_MARGIN_MM[0], d + DEPTH_MARGIN_MM[1]]
    for dotted, value in (overrides or {}).items():
        set_param(sub["params"], dotted, value)
    setting = {
        "true_line_px": [np.round(start, 2).tolist(), np.round(end, 2).tolist()],
        "line_px": clicks,
        "depth_range_mm": sub["params"]["depth_range_mm"],
        "mounts_z_mm": {arm: m["position_mm"][2] for arm, m in scene["arms"].items()},
        "mode": mode,
        **({"motion": sc["motion"]} if mode != "static" else {}),
    }
    return doc, setting


# ----------------------------------------------------------------------------- one run


class GroundTruthProbe:
    """An engine listener reading the backend's ground truth while the run goes on.

    * the true line points just before each psm1 jaw opening (the dissection the phantom counts
      happens when that opening completes), keyed by the index the dissection will get in
      ``backend.dissections``;
    * for each successful perception: the measured groove depth at every profile point against the
      true depth there (the profile pixel's ray meets the phantom plane at (u, v), whose arc position
      s along the line gives ``phantom.groove_depth_at(s)``). The phantom does not change between a
      capture and its perception event, so both describe the same groove.
    """

    def __init__(self, arm: str, subtask: str, camera: dict, target_depth_mm: float):
        self.arm = arm
        self.subtask = subtask
        self.target_depth_mm = target_depth_mm
        w, h = camera["image_size_px"]
        self.f, self.cx, self.cy = float(camera["focal_px"]), (w - 1) / 2.0, (h - 1) / 2.0
        self.engine = None
        self.before: dict[int, np.ndarray] = {}
        self.depth: list[dict] = []

    def __call__(self, event: dict) -> None:
        backend = self.engine.backend if self.engine is not None else None
        if backend is None or getattr(backend, "phantom", None) is None:
            return
        if event["type"] == "command" and event.get("arm") == self.arm and event.get("command") == "jaw.move_jp":
            self.before[len(backend.dissections)] = backend.phantom.line_points()[1]
        elif event["type"] == "perception" and event.get("subtask") == self.subtask and event.get("status") == "ok":
            self.depth.append(self._compare(backend.phantom, event))

    def _compare(self, phantom, event: dict) -> dict:
        px = np.array([[np.nan, np.nan] if p is None or p[0] is None else p for p in event["profile_px"]], float)
        measured = np.array([np.nan if v is None else v for v in event["groove_depth_mm"]], float)
        rays = np.column_stack([(px[:, 0] - self.cx) / self.f, (px[:, 1] - self.cy) / self.f, np.ones(len(px))])
        n = phantom.pose.rotation[:, 2]
        t = float(n @ phantom.pose.origin_mm) / (rays @ n)
        uvw = phantom.pose.to_plane(rays * t[:, None])
        s, _ = phantom.segment.coordinates(uvw[:, 0], uvw[:, 1])
        true = np.asarray(phantom.groove_depth_at(s), float)
        ok = np.isfinite(measured) & np.isfinite(true)
        err = measured[ok] - true[ok]
        return {
            "iteration": event.get("iteration"),
            "points": int(ok.sum()),
            "bias_mm": round(float(err.mean()), 3) if ok.any() else None,
            "mae_mm": round(float(np.abs(err).mean()), 3) if ok.any() else None,
            "true_mean_mm": round(float(true[ok].mean()), 3) if ok.any() else None,
            "measured_exposure": round(float(np.mean(measured[ok] >= self.target_depth_mm)), 4) if ok.any() else None,
            "true_exposure_on_profile": round(float(np.mean(true[ok] >= self.target_depth_mm)), 4) if ok.any() else None,
        }


class ClickingOperator:
    """The operator of a ``tracking on`` run: a record listener that answers each line request of
    the console's :class:`~spm.console.operator.Operator` at once with the true line ends in the
    frame the request shows (the phantom has not moved since that capture) plus the scenario's
    click noise, as a surgeon clicking on the page would."""

    def __init__(self, operator, camera: dict, click_noise_px):
        self.operator, self.camera, self.noise = operator, camera, np.asarray(click_noise_px, float)
        self.engine = None
        self.requests = 0

    def __call__(self, event: dict) -> None:
        if event["type"] != "operator_request" or event.get("kind") != "line":
            return
        from spm_builtins.backends.phantom import StereoRigParams, render

        cam = self.camera
        rig = StereoRigParams(image_size_px=list(cam["image_size_px"]), focal_px=cam["focal_px"], baseline_mm=cam["baseline_mm"])
        line = render(self.engine.backend.phantom, rig).line_px
        w, h = cam["image_size_px"]
        points = [np.clip(np.round(end + noise), [0, 0], [w - 1, h - 1]).tolist() for end, noise in ((line[0], self.noise[0]), (line[-1], self.noise[1]))]
        self.requests += 1
        problem = self.operator.command("mark", "bench", request=event["request"], points=points)
        if problem is not None:
            raise RuntimeError(f"the bench's mark was refused: {problem}")


def dissection_errors(phantom, dissections: list[dict], arm: str, snapshots: dict[int, np.ndarray]) -> list[dict]:
    """Each dissection of ``arm`` against the true line, in the phantom's plane as it was then
    (``tip_plane_mm``: exact when the scene moves; camera-frame distances use the line points as
    they were at the jaw opening, ``snapshots``, and at the end, carried into the plane)."""
    length = phantom.line_length_mm
    end_line = phantom.pose.to_plane(phantom.line_points()[1])
    out = []
    for i, d in enumerate(dissections):
        if d["arm"] != arm:
            continue
        tip = np.asarray(d["tip_camera_mm"], float)
        tip_plane = np.asarray(d.get("tip_plane_mm", phantom.pose.to_plane(tip)), float)
        s, offset = phantom.line_position(tip_plane[:2])
        beyond = max(0.0, -s, s - length)
        at_time = snapshots.get(i)
        out.append(
            {
                "s_mm": round(s, 3),
                "offset_mm": round(abs(offset), 3),
                "line_mm": round(math.hypot(offset, beyond), 3),
                "d3_mm": None if at_time is None else round(float(np.min(np.linalg.norm(at_time - tip, axis=1))), 3),
                "d3_end_mm": round(float(np.min(np.linalg.norm(end_line - tip_plane, axis=1))), 3),
                "below_surface_mm": round(d["below_surface_mm"], 3),
                "depth_before_mm": round(d["step"].depth_before_mm, 3),
                "gain": round(d["step"].gain, 3),
            }
        )
    return out


def run_scenario(base: dict, sc: dict, work: Path, fixed_mounts: bool, overrides: dict | None = None, mode: str = "static") -> dict:
    from spm.console.operator import Operator
    from spm.diagnostics import WorkflowError
    from spm.plan.validate import validate_file
    from spm.run.engine import Engine

    doc, setting = make_variant(base, sc, fixed_mounts, overrides, mode)
    folder = work / f"scenario_{sc['index']:03d}" / mode.replace(" ", "_")
    folder.mkdir(parents=True)
    shutil.copytree(WORKFLOW.parent / "lib", folder / "lib")
    path = folder / "workflow.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    sub_id = dissection_subtask(doc)["id"]
    arm = dissection_subtask(doc)["arm"]
    row = {**{k: sc[k] for k in ("index", "texture", "rotation_deg", "distance_mm", "phantom_seed", "engine_seed")}, **setting}

    t0 = time.perf_counter()
    try:
        wf = validate_file(path)
    except WorkflowError as exc:
        row.update(
            success=False, status="invalid", reason="; ".join(str(e) for e in exc.errors)[:500], exit_code=2, iterations=None,
            validate_s=time.perf_counter() - t0, run_s=0.0, wall_s=time.perf_counter() - t0, dissections=[],
        )
        return row
    t1 = time.perf_counter()
    sub_spec = dissection_subtask(doc)
    camera = doc["setup"]["cameras"][sub_spec["params"].get("camera", "stereo")]
    target_depth = next(s for s in wf.subtasks() if s.id == sub_id).plan_ctx.params.target_depth_mm
    snaps = GroundTruthProbe(arm, sub_id, camera, target_depth)
    listeners: list = [snaps]
    operator = clicker = None
    if mode == "tracking on":
        operator = Operator()
        clicker = ClickingOperator(operator, camera, sc["click_noise_px"])
        listeners.append(clicker)
    engine = Engine(wf, folder / "run", seed=sc["engine_seed"], listeners=listeners, operator=operator)
    snaps.engine = engine
    if clicker is not None:
        clicker.engine = engine
    c1 = time.process_time()
    result = engine.run()
    t2 = time.perf_counter()
    cpu = time.process_time() - c1

    sub = next((r for r in result.results if r.id == sub_id), None)
    backend = engine.backend
    phantom = backend.phantom
    p = next(s for s in wf.subtasks() if s.id == sub_id).plan_ctx.params
    row.update(
        success=bool(sub is not None and sub.status == "succeeded" and result.exit_code == 0),
        status=sub.status if sub else result.status,
        reason=sub.reason if sub else result.reason,
        exit_code=result.exit_code,
        iterations=sub.iterations if sub else 0,
        sim_s=round(sub.duration_s, 2) if sub else None,
        validate_s=round(t1 - t0, 4),
        run_s=round(t2 - t1, 4),
        wall_s=round(t2 - t0, 4),
        run_cpu_s=round(cpu, 4),
        true_exposure_duct=round(phantom.exposure_fraction(DUCT_DEPTH_MM), 4),
        true_exposure_target=round(phantom.exposure_fraction(p.target_depth_mm), 4),
        exposed_fraction=p.exposed_fraction,
        target_depth_mm=p.target_depth_mm,
        duct_exposed=bool(phantom.exposure_fraction(DUCT_DEPTH_MM) >= p.exposed_fraction),
        perceived_exposure=_last_perceived_exposure(folder / "run"),
        depth_check=snaps.depth[-1] if snaps.depth else None,
        depth_bias_first_mm=snaps.depth[0]["bias_mm"] if snaps.depth else None,
        depth_bias_last_mm=snaps.depth[-1]["bias_mm"] if snaps.depth else None,
        depth_bias_mean_mm=round(float(np.mean([d["bias_mm"] for d in snaps.depth if d["bias_mm"] is not None])), 3) if snaps.depth else None,
        dissections=dissection_errors(phantom, backend.dissections, arm, snaps.before),
        other_dissections=sum(1 for d in backend.dissections if d["arm"] != arm),
    )
    if mode != "static":
        counts = _count_events(folder / "run", ("line_tracked", "line_lost"))
        row.update(line_marks=clicker.requests if clicker else None, remarks=max(0, clicker.requests - 1) if clicker else None,
                   line_tracked=counts["line_tracked"], line_lost=counts["line_lost"], scene_moves=phantom.moves)
    return row


def _count_events(run_dir: Path, types: tuple[str, ...]) -> dict[str, int]:
    counts = dict.fromkeys(types, 0)
    with open(run_dir / "events.jsonl") as fh:
        for line in fh:
            kind = json.loads(line)["type"]
            if kind in counts:
                counts[kind] += 1
    return counts


def _last_perceived_exposure(run_dir: Path) -> float | None:
    last = None
    with open(run_dir / "events.jsonl") as fh:
        for line in fh:
            if '"perception"' in line:
                ev = json.loads(line)
                if ev["type"] == "perception" and ev.get("status") == "ok":
                    last = ev.get("exposure_fraction")
    return last


# ----------------------------------------------------------------------------- report


def _stats(values: list[float]) -> dict:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return {"n": 0}
    a = np.asarray(v)
    return {
        "n": len(v), "mean": round(float(a.mean()), 3), "median": round(float(np.median(a)), 3), "p95": round(float(np.percentile(a, 95)), 3),
        "max": round(float(a.max()), 3), "min": round(float(a.min()), 3),
    }


def _group_summary(sel: list[dict]) -> dict:
    """Success, dissection accuracy and exposure of a group of scenarios."""
    sd = [d for r in sel for d in r["dissections"]]
    return {
        "scenarios": len(sel),
        "succeeded": sum(r["success"] for r in sel),
        "dissections": len(sd),
        "within_2mm": sum(d["line_mm"] <= GOAL_LINE_MM for d in sd),
        "line_mm_max": max((d["line_mm"] for d in sd), default=None),
        "duct_exposed": sum(r.get("duct_exposed", False) for r in sel),
        "iterations_mean": _stats([r["iterations"] for r in sel]).get("mean"),
        "depth_bias_last_mm": _stats([r.get("depth_bias_last_mm") for r in sel]).get("mean"),
    }


def aggregate(rows: list[dict]) -> dict:
    dis = [d for r in rows for d in r["dissections"]]
    ok = [r for r in rows if r["success"]]
    within = [d for d in dis if d["line_mm"] <= GOAL_LINE_MM]
    by = {}
    for key in ("texture",):
        for val in sorted({r[key] for r in rows}):
            by[f"{key}={val}"] = _group_summary([r for r in rows if r[key] == val])
    for lo, hi in ((300, 350), (350, 400), (400, 450)):
        sel = [r for r in rows if lo <= r["distance_mm"] < hi or (hi == DISTANCE_MM[1] and r["distance_mm"] == hi)]
        by[f"distance={lo}-{hi}"] = _group_summary(sel)
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    return {
        "scenarios": len(rows),
        "succeeded": len(ok),
        "success_rate": round(len(ok) / len(rows), 4) if rows else None,
        "statuses": statuses,
        "iterations_to_exposure": _stats([r["iterations"] for r in ok]),
        "dissections": len(dis),
        "within_2mm": len(within),
        "within_2mm_fraction": round(len(within) / len(dis), 4) if dis else None,
        "within_3mm": sum(d["line_mm"] <= 3.0 for d in dis),
        "line_mm": _stats([d["line_mm"] for d in dis]),
        "offset_mm": _stats([d["offset_mm"] for d in dis]),
        "d3_mm": _stats([d["d3_mm"] for d in dis]),
        "d3_end_mm": _stats([d["d3_end_mm"] for d in dis]),
        "below_surface_mm": _stats([d["below_surface_mm"] for d in dis]),
        "true_exposure_duct": _stats([r.get("true_exposure_duct") for r in rows]),
        "true_exposure_duct_succeeded": _stats([r.get("true_exposure_duct") for r in ok]),
        "duct_exposed": sum(r.get("duct_exposed", False) for r in rows),
        "succeeded_but_duct_not_exposed": sum(r["success"] and not r.get("duct_exposed", False) for r in rows),
        "depth_bias_first_mm": _stats([r.get("depth_bias_first_mm") for r in rows]),
        "depth_bias_last_mm": _stats([r.get("depth_bias_last_mm") for r in rows]),
        "wall_s": _stats([r["wall_s"] for r in rows]),
        "run_cpu_s": _stats([r.get("run_cpu_s") for r in rows]),
        "run_s": _stats([r["run_s"] for r in rows]),
        "validate_s": _stats([r["validate_s"] for r in rows]),
        "by": by,
    }


def goals(agg: dict, rows: list[dict]) -> list[dict]:
    dis = agg["dissections"]
    worst_wall = agg["wall_s"].get("max")
    return [
        {
            "goal": f">= {GOAL_SUCCESS:.0%} of scenarios expose the target",
            "value": f"{agg['succeeded']}/{agg['scenarios']} ({agg['success_rate']:.1%})",
            "met": agg["success_rate"] is not None and agg["success_rate"] >= GOAL_SUCCESS,
        },
        {
            "goal": f"every single dissection within {GOAL_LINE_MM:g} mm of the true line",
            "value": f"{agg['within_2mm']}/{dis} within {GOAL_LINE_MM:g} mm, worst {agg['line_mm'].get('max', float('nan'))} mm" if dis else "no dissections",
            "met": dis > 0 and agg["within_2mm"] == dis,
        },
        {
            "goal": f"< {GOAL_WALL_S:g} s per scenario (validate + run, wall)",
            "value": f"max {worst_wall} s, mean {agg['wall_s'].get('mean')} s" if worst_wall is not None else "-",
            "met": worst_wall is not None and all(r["wall_s"] < GOAL_WALL_S for r in rows),
        },
        {
            "goal": f">= {GOAL_SUCCESS:.0%} of scenarios truly expose the duct (ground truth: groove >= 5 mm along >= exposed_fraction of the line)",
            "value": f"{agg['duct_exposed']}/{agg['scenarios']}",
            "met": agg["scenarios"] > 0 and agg["duct_exposed"] / agg["scenarios"] >= GOAL_SUCCESS,
        },
        {
            "goal": f"a success while the duct is not exposed (a false 'exposed') in at most {GOAL_FALSE_SUCCESS:.0%} of scenarios",
            "value": f"{agg['succeeded_but_duct_not_exposed']}/{agg['scenarios']}",
            "met": agg["scenarios"] > 0 and agg["succeeded_but_duct_not_exposed"] <= GOAL_FALSE_SUCCESS * agg["scenarios"],
        },
    ]


def table(title: str, columns: list[str], rows: list[list], out=sys.stderr) -> None:
    _common.table(title, columns, rows, out, digits=2)


def print_report(rows: list[dict], agg: dict, verdicts: list[dict], config: dict, out=sys.stderr) -> None:
    mounts = "fixed (the workflow's)" if config["fixed_mounts"] else "shifted along camera z by d - 350 mm (psm1 z = d - 120, psm2 z = d - 110)"
    print(f"Calot-triangle scenario on the dry run: {len(rows)} randomised phantoms; arm mounts {mounts}", file=out)
    if config.get("param_overrides"):
        print(f"EXPERIMENT: blunt-dissection params overridden in every variant: {config['param_overrides']}", file=out)
    table(
        "per scenario",
        ["#", "texture", "rot deg", "dist mm", "status", "iter", "n diss", "max line mm", "<=2mm", "max 3-D mm", "true exp 4mm", "true exp 5mm", "perceived", "depth bias mm", "wall s", "cpu s"],
        [
            [
                r["index"],
                r["texture"],
                r["rotation_deg"],
                r["distance_mm"],
                r["status"],
                r["iterations"],
                len(r["dissections"]),
                max((d["line_mm"] for d in r["dissections"]), default=None),
                sum(d["line_mm"] <= GOAL_LINE_MM for d in r["dissections"]),
                max((d["d3_mm"] for d in r["dissections"] if d["d3_mm"] is not None), default=None),
                r.get("true_exposure_target"),
                r.get("true_exposure_duct"),
                r.get("perceived_exposure"),
                r.get("depth_bias_last_mm"),
                r["wall_s"],
                r.get("run_cpu_s"),
            ]
            for r in rows
        ],
        out,
    )
    bad = [r for r in rows if not r["success"]]
    if bad:
        print("\nnot succeeded:", file=out)
        for r in bad:
            print(f"  #{r['index']} {r['texture']} rot {r['rotation_deg']} dist {r['distance_mm']}: {r['status']}: {r['reason']}", file=out)
    far = [(r, d) for r in rows for d in r["dissections"] if d["line_mm"] > GOAL_LINE_MM]
    if far:
        print(f"\ndissections more than {GOAL_LINE_MM:g} mm from the true line:", file=out)
        for r, d in far:
            print(f"  #{r['index']} {r['texture']} rot {r['rotation_deg']} dist {r['distance_mm']}: line {d['line_mm']} mm "
                  f"(offset {d['offset_mm']}, s {d['s_mm']} of {config['line_length_mm']:g}), 3-D {d['d3_mm']} mm", file=out)
    table(
        "by texture / distance",
        ["group", "scenarios", "succeeded", "duct exposed", "mean iter", "depth bias mm", "dissections", "<=2mm", "max line mm"],
        [[k, v["scenarios"], v["succeeded"], v["duct_exposed"], v["iterations_mean"], v["depth_bias_last_mm"], v["dissections"], v["within_2mm"], v["line_mm_max"]] for k, v in agg["by"].items()],
        out,
    )

    def s(name, unit):
        st = agg[name]
        return [name, st.get("n"), st.get("mean"), st.get("median"), st.get("p95"), st.get("max"), unit]

    table(
        "aggregate",
        ["quantity", "n", "mean", "median", "p95", "max", "unit"],
        [
            s("iterations_to_exposure", "iterations"), s("line_mm", "mm"), s("offset_mm", "mm"), s("d3_mm", "mm"), s("d3_end_mm", "mm"),
            s("below_surface_mm", "mm"), s("true_exposure_duct", "fraction"), s("depth_bias_first_mm", "mm"), s("depth_bias_last_mm", "mm"), s("wall_s", "s"),
            s("run_s", "s"), s("run_cpu_s", "s"), s("validate_s", "s"),
        ],
        out,
    )
    print(f"\ndissections within 2 mm: {agg['within_2mm']}/{agg['dissections']} ({(agg['within_2mm_fraction'] or 0):.1%}); within 3 mm: {agg['within_3mm']}", file=out)
    print("\ngoals:", file=out)
    for g in verdicts:
        verdict = ("yes" if g["met"] else "no") if g.get("informational") else ("met" if g["met"] else "MISSED")
        print(f"  [{verdict}] {g['goal']}: {g['value']}", file=out)


MOVING_MODES = ("tracking on", "tracking off")


def moving_comparison(mode: str, rows: list[dict], agg: dict) -> dict:
    """One mode's line of the moving-scene comparison."""
    return {
        "mode": mode,
        "scenarios": agg["scenarios"],
        "succeeded": agg["succeeded"],
        "statuses": agg["statuses"],
        "duct_exposed": agg["duct_exposed"],
        "dissections": agg["dissections"],
        "within_2mm": agg["within_2mm"],
        "line_mm_median": agg["line_mm"].get("median"),
        "line_mm_max": agg["line_mm"].get("max"),
        "iterations_mean": agg["iterations_to_exposure"].get("mean"),
        "line_tracked": sum(r.get("line_tracked") or 0 for r in rows),
        "line_lost": sum(r.get("line_lost") or 0 for r in rows),
        "remarks": sum(r.get("remarks") or 0 for r in rows) if mode == "tracking on" else None,
        "wall_s_mean": agg["wall_s"].get("mean"),
        "run_cpu_s_mean": agg["run_cpu_s"].get("mean"),
    }


def print_comparison(comparison: list[dict], config: dict, out=sys.stderr) -> None:
    print(f"\nmoving scene: {config['motion_shift_mm_per_capture']:g} mm per capture (direction drawn per scenario), a turn in "
          f"+-{config['motion_turn_deg_per_capture_max']:g} deg per capture, captures 2..{config['motion_until_capture']}", file=out)
    table(
        "tracking on against tracking off",
        ["mode", "scenarios", "succeeded", "duct exposed", "dissections", "<=2mm", "median line mm", "max line mm", "mean iter", "tracked", "lost", "re-marks", "mean wall s", "mean cpu s"],
        [[c["mode"], c["scenarios"], c["succeeded"], c["duct_exposed"], c["dissections"], c["within_2mm"], c["line_mm_median"], c["line_mm_max"], c["iterations_mean"],
          c["line_tracked"], c["line_lost"], c["remarks"] if c["remarks"] is not None else "-", c["wall_s_mean"], c["run_cpu_s_mean"]] for c in comparison],
        out,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-n", "--scenarios", type=int, default=36)
    ap.add_argument("--quick", action="store_true", help="6 scenarios")
    ap.add_argument("--seed", type=int, default=2017, help="seed of the scenario draw")
    ap.add_argument("--json-only", action="store_true", help="no table on stderr")
    ap.add_argument("--keep", type=Path, help="keep the variants and run records in this folder")
    ap.add_argument("--fixed-mounts", action="store_true", help="keep the workflow's arm mounts at every distance")
    ap.add_argument(
        "--param", action="append", default=[], metavar="DOTTED=JSON",
        help="an experiment: set a blunt-dissection param in every variant (e.g. timeout_s=1500, perception.profile.min_groove_contrast_px=0.1); the workflow is not changed",
    )
    ap.add_argument("--only", help="comma-separated scenario indices to run (after the same draw)")
    ap.add_argument("--held-out-only", action="store_true", help="only the held-out photographs (porcine_opencas, grass, retina), in turn: textures the finder was never tuned on")
    ap.add_argument("--moving", action="store_true", help="the moving scene: every scenario with the tissue drifting between captures, run with tracking on (line: operator) and off (fixed pixels)")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.param:
        key, _, value = item.partition("=")
        if not key or not value:
            ap.error(f"--param {item!r}: expected DOTTED=JSON")
        overrides[key] = json.loads(value)
    n = 6 if args.quick else args.scenarios

    base = yaml.safe_load(WORKFLOW.read_text())
    textures = tuple(t for t in TEXTURES if t.startswith("photo:")) if args.held_out_only else TEXTURES
    scenarios = draw_scenarios(n, args.seed, textures)
    draw_motions(scenarios, args.seed)
    modes = MOVING_MODES if args.moving else ("static",)
    if args.only:
        keep = {int(i) for i in args.only.split(",")}
        scenarios = [sc for sc in scenarios if sc["index"] in keep]
    work = Path(tempfile.mkdtemp(prefix="spm-scenario-")) if args.keep is None else args.keep
    work.mkdir(parents=True, exist_ok=True)
    from spm_builtins.backends.phantom import PhantomParams

    config = {
        "workflow": str(WORKFLOW.relative_to(ROOT)),
        "scenarios": n,
        "seed": args.seed,
        "textures": list(textures),
        "rotation_deg": list(ROTATION_DEG),
        "distance_mm": list(DISTANCE_MM),
        "click_noise_px": CLICK_NOISE_PX,
        "depth_range_mm": f"[d - {DEPTH_MARGIN_MM[0]:g}, d + {DEPTH_MARGIN_MM[1]:g}]",
        "fixed_mounts": args.fixed_mounts,
        "param_overrides": overrides,
        "only": args.only,
        "mounts": "workflow's" if args.fixed_mounts else ("z shifted by d - 350 mm (psm1 z = d - 120 mm, psm2 z = d - 110 mm): "
                                                          "the fixed mounts put the phantom beyond psm1's 200 mm insertion at 450 mm"),
        "line_length_mm": math.dist(*[base["setup"]["scene"]["phantom"]["line"][k] for k in ("start_mm", "end_mm")]),
        "duct_depth_mm": DUCT_DEPTH_MM,
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "modes": list(modes),
        **({"motion_shift_mm_per_capture": MOTION_SHIFT_MM, "motion_turn_deg_per_capture_max": MOTION_TURN_DEG, "motion_until_capture": MOTION_UNTIL_CAPTURE} if args.moving else {}),
    }
    PhantomParams.model_validate(base["setup"]["scene"]["phantom"])  # fail early on a bad base
    rows = []
    try:
        for sc in scenarios:
            for mode in modes:
                row = run_scenario(base, sc, work, args.fixed_mounts, overrides, mode)
                rows.append(row)
                if not args.json_only:
                    nd = len(row["dissections"])
                    worst = max((d["line_mm"] for d in row["dissections"]), default=float("nan"))
                    label = "" if mode == "static" else f" {mode:12s}"
                    print(f"  #{sc['index']:2d} {sc['texture']:12s} rot {sc['rotation_deg']:5.1f} dist {sc['distance_mm']:5.1f}{label}: {row['status']:9s} "
                          f"{row['iterations']} it, {nd} diss, worst {worst:.2f} mm, {row['wall_s']:.2f} s", file=sys.stderr, flush=True)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    if not args.moving:
        agg = aggregate(rows)
        verdicts = goals(agg, rows)
        if not args.json_only:
            print_report(rows, agg, verdicts, config)
        json.dump({"config": config, "aggregate": agg, "goals": verdicts, "scenarios": rows}, sys.stdout, indent=1)
    else:
        by_mode = {mode: [r for r in rows if r["mode"] == mode] for mode in modes}
        aggs = {mode: aggregate(sel) for mode, sel in by_mode.items()}
        verdicts = {mode: goals(aggs[mode], sel) for mode, sel in by_mode.items()}
        comparison = [moving_comparison(mode, by_mode[mode], aggs[mode]) for mode in modes]
        if not args.json_only:
            for mode in modes:
                print(f"\n===== moving scene, {mode} =====", file=sys.stderr)
                print_report(by_mode[mode], aggs[mode], verdicts[mode], config)
            print_comparison(comparison, config)
        json.dump({"config": config, "comparison": comparison, "aggregate": aggs, "goals": verdicts, "scenarios": rows}, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
