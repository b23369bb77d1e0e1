"""The PyBullet backend: physics rate, rendering, tracking, and the Calot-triangle scenario's wall time.

What it measures (all in one run, so the machine's load is shared by backend and baseline)
    - ``physics``: simulated steps per wall second of ``World.step`` (physics plus the tissue and
      grasp monitors) with both arms holding still, and with the dissector's jaws opening inside
      the connective layer (live elements and fibres); baseline: bare ``stepSimulation`` of an
      empty PyBullet world, and of a world holding the same bodies without our monitors.
    - ``render``: milliseconds per rendered 640 x 480 stereo pair (two TinyRenderer views and
      the sensor noise) of the scene; baseline: two bare ``getCameraImage`` calls of an empty world.
    - ``tracking``: commanded (the straight line's point for the current step) versus measured
      (forward kinematics of the simulated joints) tool tip during straight moves of 60 mm at 5,
      10, 20 and 30 mm/s: RMS and max during the move, and the error once the move completed.
    - ``scenario``: ``workflows/cholecystectomy.yaml`` run by the engine with ``--backend pybullet``
      (seed 1): wall time, simulated time, dissection iterations, fibres broken, the true exposure
      of the duct (groove at least 5 mm deep along the line) and the run's status; the same
      workflow on the dry-run backend as the baseline. Goal: under 60 s here.
    - ``variants`` (``--variants N``): the first N of ``bench/scenario.py``'s randomised scenarios
      (texture, rotation 0-60 deg, distance 300-450 mm, the surgeon's clicks with noise; the same
      draw) on the pybullet backend, each also on the dry run; the retraction grasps the top layer's
      flap where it lies on the turned phantom (off the dissection line, as a surgeon would). Reported per scenario: status, iterations, wall time, the
      true exposure at the end.

How to run
    make bench
    .venv/bin/python bench/pybullet_backend.py [--json-only] [--no-scenario] [--no-docs]

The tables go to stderr and into this benchmark's section of docs/benchmarks.md (not with
--json-only or --no-docs); the JSON to stdout.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
# this file is named like the library it measures: keep its folder off the import path, so that
# ``import pybullet`` finds PyBullet, and load the benchmarks' helpers by file
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]
sys.path.insert(0, str(ROOT / "tests"))
_spec = importlib.util.spec_from_file_location("_common", HERE / "_common.py")
_common = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_common)
rounded, table = _common.rounded, _common.table
_spec = importlib.util.spec_from_file_location("_docs", HERE / "_docs.py")
_docs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_docs)

from pybullet_support import enabled, make_backend, to_base  # noqa: E402 - after the benchmarks' helpers are loaded

from spm.geometry import Pose  # noqa: E402 - as above


def steps_per_s(step, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        step()
    return n / (time.perf_counter() - t0)


def bench_physics(n: int) -> dict:
    from spm_builtins.backends.pybullet.world import World

    empty = World(120.0)
    bare_empty = steps_per_s(empty.client.stepSimulation, n)
    empty.close()
    be = enabled(make_backend())
    bare_scene = steps_per_s(be.world.client.stepSimulation, n)
    idle = steps_per_s(be.world.step, n)
    # the jaws inside the groove: push to the bottom, then open slowly so the elements stay live
    arm, g = be.arms["psm1"], be.tissue.geometry
    target = to_base(be, "psm1", g.to_world(np.array([30.0, 0.0, float(be.tissue.depth_at(30.0))])))
    arm.move_cp(Pose.from_position(target + np.array([0, 0, -0.003])), 0.02).wait(30)  # 3 mm below the groove's bottom
    live_before = len(be.tissue.live)
    motion = arm.jaw.move_jp(math.radians(50), math.radians(5))
    t0, s0 = time.perf_counter(), be.world.steps
    motion.wait(30)
    in_tissue = (be.world.steps - s0) / (time.perf_counter() - t0)
    out = {
        "bare_empty_world": bare_empty,
        "bare_same_bodies": bare_scene,
        "idle_arms": idle,
        "jaws_opening_in_tissue": in_tissue,
        "live_elements": max(live_before, len(be.tissue.live)),
        "fibres_broken": len(be.tissue.breaks),
        "physics_hz": 1.0 / be.world.dt,
        "real_time_factor_in_tissue": in_tissue * be.world.dt,
    }
    be.stop()
    return out


def bench_render(n: int) -> dict:
    from spm_builtins.backends.pybullet.camera import projection_matrix, view_matrix
    from spm_builtins.backends.pybullet.world import World

    empty = World(120.0)
    c = empty.client
    proj, views = projection_matrix(640, 480, 1200.0), [view_matrix(np.zeros(3)), view_matrix(np.array([50.0, 0, 0]))]
    bare = []
    for _ in range(n):
        t0 = time.perf_counter()
        for view in views:
            c.getCameraImage(640, 480, view, proj, renderer=c.ER_TINY_RENDERER, flags=c.ER_NO_SEGMENTATION_MASK)
        bare.append((time.perf_counter() - t0) * 1000)
    empty.close()
    be = enabled(make_backend())
    cam = be.cameras["stereo"]
    ours = []
    for _ in range(n):
        t0 = time.perf_counter()
        cam.get_stereo(1.0)
        ours.append((time.perf_counter() - t0) * 1000)
    be.stop()
    return {
        "scene_pair_ms_median": float(np.median(ours)), "scene_pair_ms_best": float(np.min(ours)), "bare_empty_pair_ms_median": float(np.median(bare)),
        "ratio": float(np.median(ours) / np.median(bare)),
    }


def bench_tracking() -> list[dict]:
    return [track_one_move(speed) for speed in (5.0, 10.0, 20.0, 30.0)]


def track_one_move(speed_mm_s: float) -> dict:
    """One 60 mm move at ``speed_mm_s`` on a fresh backend: the tip's distance to the commanded point at every
    simulation step (mm)."""
    be = enabled(make_backend())
    arm = be.arms["psm1"]
    start = arm.measured_cp().pose
    goal = Pose.from_position(start.position + np.array([0.03, 0.02, -0.045]) * (60 / np.linalg.norm([30, 20, 45])))
    motion = arm.move_cp(goal, speed_mm_s / 1000.0)
    length = start.distance_to(goal)
    errors = []

    def sample():
        t = be.world.now() - motion.t0
        f = min(1.0, t * motion.speed_m_s / length)
        commanded = start.position + (goal.position - start.position) * f
        errors.append(float(np.linalg.norm(arm.body.tip_pose().position - commanded)) * 1000)

    be.world.on_step(sample)
    motion.wait(60)
    final = arm.measured_cp().pose.distance_to(goal) * 1000
    e = np.array(errors)
    be.stop()
    return {"speed_mm_s": speed_mm_s, "length_mm": length * 1000, "rms_mm": float(np.sqrt(np.mean(e**2))), "max_mm": float(e.max()), "final_mm": final}


def bench_scenario() -> dict:
    from spm.plan.validate import validate_file
    from spm.run.engine import Engine

    out = {}
    for backend in ("pybullet", "dry-run"):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            wf = validate_file(ROOT / "workflows" / "cholecystectomy.yaml", backend=backend)
            engine = Engine(wf, Path(tmp) / "run", seed=1)
            result = engine.run()
            wall = time.perf_counter() - t0
            sub = next(r for r in result.results if r.id == "dissect_calot_triangle")
            row = {"status": result.status, "exit_code": result.exit_code, "wall_s": wall, "sim_s": engine.backend.clock.now(), "iterations": sub.iterations}
            if backend == "pybullet":
                tissue = engine.backend.tissue
                row.update(fibres_broken=len(tissue.breaks), true_exposure_5mm=tissue.exposure_fraction(5.0), render_ms_median=float(np.median(engine.backend.cameras["stereo"].render_ms)))
            else:
                row.update(true_exposure_5mm=engine.backend.phantom.exposure_fraction(5.0))
            out[backend] = row
    out["goal_under_60s"] = out["pybullet"]["wall_s"] < 60.0 and out["pybullet"]["status"] == "succeeded"
    return out


def _scenario_module():
    spec = importlib.util.spec_from_file_location("bench_scenario", HERE / "scenario.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _retract_at_the_flap(doc: dict) -> None:
    """Make the workflow's retraction grasp the top layer's flap where it lies on this variant's
    phantom: the flap is part of the tissue (plane (u, v), so it turns with the phantom), and the
    surgeon has the retractor grasp it there (in psm2's base frame)."""
    from spm_builtins.backends.phantom import Phantom, PhantomParams
    from spm_builtins.backends.phantom.scene import SceneSpec
    from spm_builtins.backends.pybullet.options import TissueOptions

    scene = SceneSpec.model_validate(doc["setup"]["scene"])
    u, v = TissueOptions().top_layer_uv_mm
    flap = Phantom(PhantomParams.model_validate(doc["setup"]["scene"]["phantom"])).pose.to_camera(np.array([u, v, 0.0]))
    rot, t = scene.mount("psm2").hand_eye()
    grasp = (rot @ flap + t).round(3).tolist()
    retraction = next(s for p in doc["procedure"]["phases"] for s in p["subtasks"] if s.get("use", "").endswith("#retract_gallbladder"))
    retraction.setdefault("with", {})["grasp_point_mm"] = grasp


def bench_variants(n: int) -> list[dict]:
    import yaml

    from spm.plan.validate import validate_file
    from spm.run.engine import Engine

    sc_mod = _scenario_module()
    base = yaml.safe_load((ROOT / "workflows" / "cholecystectomy.yaml").read_text())
    rows = []
    for sc in sc_mod.draw_scenarios(24, 2017)[:n]:
        doc, setting = sc_mod.make_variant(base, sc, fixed_mounts=False)
        _retract_at_the_flap(doc)
        row = {k: sc[k] for k in ("index", "texture", "rotation_deg", "distance_mm")}
        for backend in ("pybullet", "dry-run"):
            with tempfile.TemporaryDirectory() as tmp:
                folder = Path(tmp)
                shutil.copytree(ROOT / "workflows" / "lib", folder / "lib")
                path = folder / "workflow.yaml"
                path.write_text(yaml.safe_dump(doc, sort_keys=False))
                t0 = time.perf_counter()
                engine = Engine(validate_file(path, backend=backend), folder / "run", seed=sc["engine_seed"])
                result = engine.run()
                sub = next(r for r in result.results if r.id == "dissect_calot_triangle")
                truth = engine.backend.tissue if backend == "pybullet" else engine.backend.phantom
                row[backend] = {"status": sub.status, "reason": sub.reason, "iterations": sub.iterations, "wall_s": time.perf_counter() - t0, "true_exposure_5mm": truth.exposure_fraction(5.0)}
        rows.append(row)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json-only", action="store_true")
    ap.add_argument("--no-scenario", action="store_true", help="skip the (about a minute long) scenario")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--renders", type=int, default=10)
    ap.add_argument("--variants", type=int, default=6, help="randomised scenarios of bench/scenario.py to run on pybullet (0: none)")
    _docs.add_docs_arguments(ap)
    args = ap.parse_args()
    with _docs.BenchSection("pybullet_backend", "pybullet_backend.py", sys.argv[1:], args.docs, enabled=not (args.json_only or args.no_docs)):
        summary = measure_and_print(args)
    print(json.dumps(summary, indent=2))
    return 0


def measure_and_print(args: argparse.Namespace) -> dict:
    """Run the measurements ``args`` ask for; print their tables on stderr unless ``--json-only``."""
    import pybullet

    summary = {"machine": {"python": platform.python_version(), "pybullet_api": pybullet.getAPIVersion(), "cpus": __import__("os").cpu_count()}}
    summary["physics"] = bench_physics(args.steps)
    summary["render"] = bench_render(args.renders)
    summary["tracking"] = bench_tracking()
    if not args.no_scenario:
        summary["scenario"] = bench_scenario()
        if args.variants:
            summary["variants"] = bench_variants(args.variants)
    summary = rounded(summary, 3)
    if not args.json_only:
        ph = summary["physics"]
        table("physics: simulated steps per wall second (120 Hz physics)", ["world", "steps/s"], [
            ["bare stepSimulation, empty world (baseline)", ph["bare_empty_world"]],
            ["bare stepSimulation, our bodies (baseline)", ph["bare_same_bodies"]],
            ["World.step, arms holding", ph["idle_arms"]],
            ["World.step, jaws opening in the tissue", ph["jaws_opening_in_tissue"]],
        ])
        r = summary["render"]
        table(
            "render: one 640 x 480 stereo pair (TinyRenderer)", ["what", "ms"],
            [["bare getCameraImage x2, empty world (baseline)", r["bare_empty_pair_ms_median"]], ["our scene, median", r["scene_pair_ms_median"]], ["our scene, best", r["scene_pair_ms_best"]]],
        )
        table(
            "tracking: commanded vs measured tool tip, 60 mm straight moves", ["speed mm/s", "RMS mm", "max mm", "at the end mm"],
            [[t["speed_mm_s"], t["rms_mm"], t["max_mm"], t["final_mm"]] for t in summary["tracking"]],
        )
        if "scenario" in summary:
            s = summary["scenario"]
            table(
                "Calot-triangle scenario (workflows/cholecystectomy.yaml, seed 1)", ["backend", "status", "wall s", "sim s", "iterations", "true exposure"],
                [[k, v["status"], v["wall_s"], v["sim_s"], v["iterations"], v["true_exposure_5mm"]] for k, v in s.items() if isinstance(v, dict)],
            )
            print(f"\ngoal: the scenario on pybullet in under 60 s: {'met' if s['goal_under_60s'] else 'NOT met'}", file=sys.stderr)
        if "variants" in summary:
            table("randomised scenarios (bench/scenario.py's draw): pybullet, dry run",
                  ["#", "texture", "rot deg", "dist mm", "pybullet", "iter", "wall s", "true exp", "dry run", "iter", "true exp"], [
                [
                    v["index"], v["texture"], v["rotation_deg"], v["distance_mm"], v["pybullet"]["status"], v["pybullet"]["iterations"],
                    v["pybullet"]["wall_s"], v["pybullet"]["true_exposure_5mm"], v["dry-run"]["status"], v["dry-run"]["iterations"],
                    v["dry-run"]["true_exposure_5mm"],
                ]
                for v in summary["variants"]
            ])
            for v in summary["variants"]:
                if v["pybullet"]["status"] != "succeeded":
                    print(f"  #{v['index']} pybullet {v['pybullet']['status']}: {v['pybullet']['reason']}", file=sys.stderr)
    return summary


if __name__ == "__main__":
    raise SystemExit(main())
