"""Benchmark of ``spm validate``: how long :func:`spm.validate.validate_file` takes as workflows grow.

What it measures
    For workflows of 10, 100, 1,000 and 10,000 subtasks (generated in a temporary directory), the
    wall time of ``validate_file(path)``: the whole pipeline, i.e. reading and parsing the YAML with
    marks, ``use`` composition, the schema of every node, the plugins' params, ``after`` references,
    requirements and the static motion plan of every subtask checked against its arm's limits.
    The clock stops when ``validate_file`` returns the validated workflow. Freeing that workflow
    afterwards (a caller keeps it, to run it) is timed separately and reported as "release".
    Each size is validated N times (default 5; best and median reported). As a baseline measured in the same
    run, the same file is read and parsed bare with ``yaml.load(text, Loader=yaml.CSafeLoader)``
    (``SafeLoader`` when PyYAML has no libyaml), so the ratio validate/parse says how much the
    validation costs beyond YAML parsing.

    The generated workflows look like real ones: phases of 10 subtasks, each a surgeon hand-over,
    a ``retraction`` on psm2 (two phases in three; the third gives psm2 a ``sequence`` instead),
    ``sequence`` subtasks of 4-6 primitives (move_to, penetrate, open_jaw, pull_out, close_jaw,
    retreat) that stay inside the arm's workspace, ``after:`` references to earlier subtasks (in
    the phase and in the previous phase) and a closing surgeon check. The setup (psm1, psm2, their
    workspace, speed limits and safe poses, a stereo camera, the dry-run backend) is the one in
    workflows/cholecystectomy.yaml. Every generated workflow must validate without error; the
    benchmark stops with an AssertionError otherwise.

    Reported per size: subtasks, file size, validate median and best (s), per-subtask time (us,
    from the median), release median (s), baseline parse median (s) and the ratio validate/parse (medians). Then the
    linearity check (per-subtask time at 10,000 over that at 1,000; near 1 means linear) and
    whether 10,000 subtasks validate in under 2 s (median), as ``target_10000_under_2s``.

    One validation of a small workflow runs first and is not timed, so that loading the plugins
    (cached per process) is not charged to the smallest size.

How to run
    make bench
    .venv/bin/python bench/validate.py                # table on stderr, one JSON object on stdout
    .venv/bin/python bench/validate.py --json-only    # JSON only
    .venv/bin/python bench/validate.py --sizes 10,1000 --repeat 7

The exit code is 0 whether or not the target is met (this is a benchmark, not a test); the
verdict is printed. It is non-zero only if a generated workflow fails to validate.
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

import yaml

from spm.diagnostics import WorkflowError
from spm.validate import validate_file

try:
    BASELINE_LOADER = yaml.CSafeLoader
except AttributeError:  # PyYAML built without libyaml
    BASELINE_LOADER = yaml.SafeLoader

DEFAULT_SIZES = (10, 100, 1000, 10000)
TARGET_SIZE = 10000
TARGET_S = 2.0
PHASE_SIZE = 10

SETUP = """\
setup:
  backend: dry-run
  arms:
    psm1:                      # the dissector
      tool: large_needle_driver
      workspace:
        yaw_deg: [-60, 60]
        pitch_deg: [-45, 45]
        insertion_mm: [25, 200]
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}
      safe_stop: {jaw: keep, retreat: true, speed_mm_s: 10}
    psm2:                      # the retractor
      tool: large_needle_driver
      workspace:
        yaw_deg: [-60, 60]
        pitch_deg: [-45, 45]
        insertion_mm: [25, 200]
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}
      safe_stop: {jaw: open, retreat: true, speed_mm_s: 10}
  cameras:
    stereo:
      image_size_px: [640, 480]
      focal_px: 800
      baseline_mm: 5
  backends:
    dry-run:
      tracking_noise_mm: 0.05
"""


# ------------------------------------------------------------------------------ generation
def _vec(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:g}" for v in values) + "]"


def _target(rng: random.Random) -> list[float]:
    """A tip position well inside the workspace (yaw, pitch < 20 deg, insertion 90-150 mm)."""
    return [round(rng.uniform(-30, 30), 1), round(rng.uniform(-30, 30), 1), round(rng.uniform(-140, -90), 1)]


def _surgeon(sid: str, name: str, after: list[str]) -> list[str]:
    lines = [f"        - id: {sid}", f"          name: {name}", "          performed_by: surgeon"]
    if after:
        lines.append(f"          after: [{', '.join(after)}]")
    return lines


def _retraction(sid: str, rng: random.Random) -> list[str]:
    grasp = [round(rng.uniform(-20, 20), 1), round(rng.uniform(-20, 20), 1), round(rng.uniform(-130, -100), 1)]
    pull = [round(rng.uniform(-8, 8), 1), round(rng.uniform(0, 15), 1), round(rng.uniform(4, 12), 1)]
    return [
        f"        - id: {sid}",
        "          name: Retract the tissue to expose the dissection plane",
        "          type: retraction",
        "          arm: psm2",
        "          params:",
        f"            grasp_point_mm: {_vec(grasp)}",
        f"            pull_mm: {_vec(pull)}",
        f"            approach_offset_mm: {rng.choice([15, 20, 25])}",
        f"            speed_mm_s: {rng.choice([10, 15, 20])}",
        "            pull_speed_mm_s: 5",
        f"            open_jaw_deg: {rng.choice([40, 45, 50])}",
    ]


def _sequence(sid: str, arm: str, after: list[str], rng: random.Random) -> list[str]:
    move = f"move_to: {{position_mm: {_vec(_target(rng))}, speed_mm_s: {rng.choice([8, 10, 12, 15])}}}"
    penetrate = f"penetrate: {{depth_mm: {rng.choice([2, 2.5, 3, 4])}, speed_mm_s: 2}}"
    open_jaw = f"open_jaw: {{angle_deg: {rng.choice([40, 45, 50])}}}"
    pull_out = f"pull_out: {{distance_mm: {rng.choice([4, 5, 6, 8])}, speed_mm_s: 5}}"
    close_jaw = "close_jaw: {}"
    retreat = f"retreat: {{speed_mm_s: {rng.choice([15, 20, 25])}}}"
    shape = rng.choice(
        [
            [move, penetrate, open_jaw, pull_out, close_jaw, retreat],  # 6: the full blunt-dissection motion
            [move, penetrate, open_jaw, pull_out, close_jaw],  # 5: stays near the tissue for the next one
            [move, penetrate, pull_out, retreat],  # 4: probe only
            [move, open_jaw, pull_out, close_jaw],  # 4: spread without penetrating
        ]
    )
    lines = [
        f"        - id: {sid}",
        "          name: Spread the tissue between the layers",
        "          type: sequence",
        f"          arm: {arm}",
    ]
    if after:
        lines.append(f"          after: [{', '.join(after)}]")
    lines.append("          primitives:")
    lines += [f"            - {p}" for p in shape]
    return lines


def generate(n_subtasks: int, seed: int = 0) -> str:
    """The YAML text of a valid workflow with exactly ``n_subtasks`` subtasks."""
    rng = random.Random(seed)
    lines = [
        f"# Generated by bench/validate.py: {n_subtasks} subtasks",
        "spm: 1",
        "procedure:",
        f"  id: bench_{n_subtasks}",
        f"  name: Benchmark procedure with {n_subtasks} subtasks",
        "  phases:",
    ]
    previous_last: str | None = None
    made = 0
    phase = 0
    while made < n_subtasks:
        count = min(PHASE_SIZE, n_subtasks - made)
        with_retraction = phase % 3 != 2
        lines += [f"    - id: phase_{phase:04d}", f"      name: Phase {phase}", "      subtasks:"]
        ids: list[str] = []
        for slot in range(count):
            sid = f"p{phase:04d}_s{slot:02d}"
            if slot == 0:
                lines += _surgeon(sid, "Surgeon hand-over, expose the field", [previous_last] if previous_last else [])
            elif slot == count - 1 and count >= 3:
                lines += _surgeon(sid, "Surgeon hand-over, check the critical view", [ids[-1], ids[1]])
            elif slot == 1 and with_retraction:
                lines += _retraction(sid, rng)
            elif slot == 1:
                lines += _sequence(sid, "psm2", [ids[0]], rng)
            else:
                # the first dissection step waits for the retraction; later ones sometimes chain
                after = [ids[1]] if slot == 2 else ([ids[-1]] if rng.random() < 0.4 else [])
                lines += _sequence(sid, "psm1", after, rng)
            ids.append(sid)
        previous_last = ids[-1]
        made += count
        phase += 1
        lines.append("")
    return "\n".join(lines) + "\n" + SETUP


# ------------------------------------------------------------------------------ measurement
def check_valid(path: Path, n_subtasks: int) -> None:
    """Assert that ``path`` validates and holds ``n_subtasks`` subtasks, robot ones all plan-checked."""
    try:
        wf = validate_file(path)
    except WorkflowError as exc:
        shown = "\n".join(str(d) for d in exc.diagnostics[:20]) if hasattr(exc, "diagnostics") else str(exc)
        raise AssertionError(f"generated workflow {path} does not validate:\n{shown}") from None
    subs = list(wf.subtasks())
    if len(subs) != n_subtasks:
        raise AssertionError(f"{path}: expected {n_subtasks} subtasks, validate_file returned {len(subs)}")
    unchecked = [s.id for s in subs if s.spec.performed_by == "robot" and s.plan is None]
    if unchecked:
        raise AssertionError(f"{path}: robot subtasks without a static plan: {unchecked[:5]}")


def timed_validation(path: Path, repeat: int) -> tuple[list[float], list[float]]:
    """Wall times of ``validate_file(path)``, up to its return of the validated workflow, and of
    releasing that workflow afterwards (a caller keeps it to run it: freeing its objects is not
    validation, but it is measured too)."""
    validate_times, release_times = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        workflow = validate_file(path)
        t1 = time.perf_counter()
        del workflow
        release_times.append(time.perf_counter() - t1)
        validate_times.append(t1 - t0)
    return validate_times, release_times


def timed(fn, repeat: int) -> list[float]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def default_repeat(n_subtasks: int) -> int:
    return 5


def bench_size(directory: Path, n_subtasks: int, repeat: int | None) -> dict:
    path = directory / f"bench_{n_subtasks}.yaml"
    path.write_text(generate(n_subtasks), encoding="utf-8")
    check_valid(path, n_subtasks)
    n = repeat or default_repeat(n_subtasks)

    validate_times, release_times = timed_validation(path, n)
    parse_times = timed(lambda: yaml.load(path.read_text(encoding="utf-8"), Loader=BASELINE_LOADER), n)

    v_median = statistics.median(validate_times)
    p_median = statistics.median(parse_times)
    return {
        "subtasks": n_subtasks,
        "file_bytes": path.stat().st_size,
        "repeat": n,
        "validate_median_s": v_median,
        "validate_best_s": min(validate_times),
        "release_median_s": statistics.median(release_times),
        "per_subtask_us": v_median / n_subtasks * 1e6,
        "parse_median_s": p_median,
        "parse_best_s": min(parse_times),
        "ratio_validate_parse": v_median / p_median if p_median > 0 else None,
    }


def run(sizes: list[int], repeat: int | None) -> dict:
    with tempfile.TemporaryDirectory(prefix="spm-bench-") as tmp:
        directory = Path(tmp)
        warm = directory / "warmup.yaml"
        warm.write_text(generate(PHASE_SIZE, seed=1), encoding="utf-8")
        check_valid(warm, PHASE_SIZE)  # loads the plugins once, untimed
        results = [bench_size(directory, n, repeat) for n in sizes]

    by_size = {r["subtasks"]: r for r in results}
    linearity = None
    if 1000 in by_size and TARGET_SIZE in by_size:
        linearity = by_size[TARGET_SIZE]["per_subtask_us"] / by_size[1000]["per_subtask_us"]
    target = by_size[TARGET_SIZE]["validate_median_s"] < TARGET_S if TARGET_SIZE in by_size else None
    return {
        "benchmark": "spm.validate.validate_file",
        "python": platform.python_version(),
        "platform": platform.platform(),
        "pyyaml": yaml.__version__,
        "baseline_loader": BASELINE_LOADER.__name__,
        "results": results,
        "linearity_10000_vs_1000": linearity,
        "target_s": TARGET_S,
        "target_10000_under_2s": target,
    }


# ------------------------------------------------------------------------------ output
def table(report: dict) -> str:
    head = ["subtasks", "file", "validate med (s)", "validate best (s)", "per subtask (us)", "release med (s)", "parse med (s)", "validate/parse"]
    rows = []
    for r in report["results"]:
        ratio = r["ratio_validate_parse"]
        rows.append(
            [
                f"{r['subtasks']:,}",
                f"{r['file_bytes'] / 1024:,.1f} KiB",
                f"{r['validate_median_s']:.4f}",
                f"{r['validate_best_s']:.4f}",
                f"{r['per_subtask_us']:,.1f}",
                f"{r['release_median_s']:.4f}",
                f"{r['parse_median_s']:.4f}",
                f"{ratio:.1f}x" if ratio is not None else "-",
            ]
        )
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]
    out = [
        f"validate_file benchmark (Python {report['python']}, PyYAML {report['pyyaml']}, baseline {report['baseline_loader']}; "
        f"N = {', '.join(str(r['repeat']) for r in report['results'])})",
        "  ".join(h.rjust(w) for h, w in zip(head, widths)),
        "  ".join("-" * w for w in widths),
    ]
    out += ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in rows]
    lin = report["linearity_10000_vs_1000"]
    out.append("")
    out.append(
        f"linearity (per-subtask time at 10,000 / at 1,000): {lin:.2f} (near 1 = linear)"
        if lin is not None
        else "linearity: needs sizes 1000 and 10000"
    )
    target = report["target_10000_under_2s"]
    if target is None:
        out.append("target (10,000 subtasks in under 2 s): not measured (size 10000 not run)")
    else:
        t = next(r for r in report["results"] if r["subtasks"] == TARGET_SIZE)["validate_median_s"]
        out.append(f"target (10,000 subtasks in under {TARGET_S:g} s, median): {'PASSED' if target else 'MISSED'} ({t:.2f} s)")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Benchmark spm.validate.validate_file on generated workflows.")
    ap.add_argument("--sizes", default=",".join(map(str, DEFAULT_SIZES)), help="comma-separated subtask counts (default: %(default)s)")
    ap.add_argument("--repeat", type=int, default=None, help="runs per size (default: 5)")
    ap.add_argument("--json-only", action="store_true", help="print only the JSON object (no table)")
    args = ap.parse_args(argv)
    try:
        sizes = [int(s.replace("_", "")) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        ap.error("--sizes takes integers, e.g. 10,100,1000")
    if not sizes or min(sizes) < 1 or (args.repeat is not None and args.repeat < 1):
        ap.error("sizes and --repeat must be positive")

    report = run(sizes, args.repeat)
    if not args.json_only:
        print(table(report), file=sys.stderr)
        sys.stderr.flush()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
