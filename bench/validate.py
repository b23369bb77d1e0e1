"""Benchmark of ``spm validate``, against the goals of issue 16, in one run.

What it measures
    1. Start-up, as a user feels it: ``spm validate -q workflows/cholecystectomy.yaml`` as a whole
       process (``python -m spm.cli.main``), wall time and peak memory (the child's maximum resident
       set, from ``os.wait4``), against a process that only imports what any such tool needs,
       ``python -c "import yaml, pydantic, pluggy, transitions, numpy"``, run alternately in the
       same loop. Goals: at most 2x the baseline's median time, at most 60 MiB. Both run as
       installed code runs, from byte code: ``PYTHONDONTWRITEBYTECODE`` is unset for them and an
       untimed first run of each writes what is missing (the libraries' was written by pip).
    2. Size: for generated workflows of 10, 100, 1,000 and 10,000 subtasks, the wall time of
       ``validate_file(path)`` in this process: the whole pipeline (reading and parsing the YAML
       with marks, ``use`` composition, the schema of every node, the plugins' params, ``after``
       references, requirements and the static motion plan of every subtask checked against its
       arm's limits). The clock stops when ``validate_file`` returns. In the same run, the bare
       libyaml parse of the same file (``yaml._yaml.CParser``, every event read: the part of the
       loader that is libyaml) is timed as its own row. Goals: 10,000 subtasks in at most 3 s,
       and linear growth, t(10,000) / t(1,000) at most 12 (medians).

    Garbage collection is in the same state for the project and every baseline: enabled, as
    Python starts (``spm`` no longer switches it), with a ``gc.collect()`` before each timed call.

    The generated workflows look like real ones: phases of 10 subtasks, each a surgeon hand-over,
    a ``retraction`` on psm2 (two phases in three; the third gives psm2 a ``sequence`` instead),
    ``sequence`` subtasks of 4-6 primitives (move_to, penetrate, open_jaw, pull_out, close_jaw,
    retreat) that stay inside the arm's workspace, ``after:`` references to earlier subtasks (in
    the phase and in the previous phase) and a closing surgeon check. The setup (psm1, psm2, their
    workspace, speed limits and safe poses, a stereo camera, the dry-run backend) is the one in
    workflows/cholecystectomy.yaml. Every generated workflow must validate without error; the
    benchmark stops with an AssertionError otherwise. One validation of a small workflow runs
    first and is not timed, so that loading the plugins is not charged to the smallest size.

How to run
    make bench                                        # also writes the table into docs/benchmarks.md
    .venv/bin/python bench/validate.py                # table on stderr (and in docs/benchmarks.md), JSON on stdout
    .venv/bin/python bench/validate.py --no-docs      # the same, docs/benchmarks.md left as it is
    .venv/bin/python bench/validate.py --json-only    # JSON only
    .venv/bin/python bench/validate.py --sizes 10,1000 --repeat 7 --startup-repeat 9

The exit code is 0 whether or not the goals are met (this is a benchmark, not a test); the
verdicts are printed. It is non-zero only if a generated workflow fails to validate.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from yaml._yaml import CParser

from spm.diagnostics import WorkflowError
from spm.plan.validate import validate_file

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "workflows" / "cholecystectomy.yaml"
BASELINE_IMPORTS = "import yaml, pydantic, pluggy, transitions, numpy"

DEFAULT_SIZES = (10, 100, 1000, 10000)
TARGET_SIZE = 10000
TARGET_S = 3.0
LINEARITY_MAX = 12.0
STARTUP_RATIO_MAX = 2.0
STARTUP_PEAK_MIB_MAX = 60.0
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
        shown = "\n".join(str(d) for d in exc.diagnostics[:20])
        raise AssertionError(f"generated workflow {path} does not validate:\n{shown}") from None
    subs = list(wf.subtasks())
    if len(subs) != n_subtasks:
        raise AssertionError(f"{path}: expected {n_subtasks} subtasks, validate_file returned {len(subs)}")
    unchecked = [s.id for s in subs if s.spec.performed_by == "robot" and s.plan is None]
    if unchecked:
        raise AssertionError(f"{path}: robot subtasks without a static plan: {unchecked[:5]}")


def timed(fn, repeat: int) -> list[float]:
    """Wall times (s) of ``fn()``, each after a full collection, the collector left as it is (on)."""
    times = []
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
        del result
    return times


def libyaml_parse(text: str) -> int:
    """Read every event libyaml produces for ``text`` (no Python values built); the event count."""
    parser = CParser(text)
    count = 0
    while parser.get_event() is not None:
        count += 1
    parser.dispose()
    return count


def _row(what: str, n_subtasks: int, file_bytes: int, times: list[float]) -> dict:
    median = statistics.median(times)
    return {
        "what": what,
        "subtasks": n_subtasks,
        "file_bytes": file_bytes,
        "repeat": len(times),
        "median_s": median,
        "best_s": min(times),
        "per_subtask_us": median / n_subtasks * 1e6,
    }


def bench_size(directory: Path, n_subtasks: int, repeat: int) -> list[dict]:
    """The validate row and the bare libyaml row of a generated workflow of ``n_subtasks``."""
    path = directory / f"bench_{n_subtasks}.yaml"
    path.write_text(generate(n_subtasks), encoding="utf-8")
    check_valid(path, n_subtasks)
    size = path.stat().st_size
    validate_times = timed(lambda: validate_file(path), repeat)
    parse_times = timed(lambda: libyaml_parse(path.read_text(encoding="utf-8")), repeat)
    return [_row("validate_file", n_subtasks, size, validate_times), _row("libyaml parse", n_subtasks, size, parse_times)]


def _run_process(argv: list[str]) -> tuple[float, float, float]:
    """Wall time (s), peak resident memory (MiB) and CPU time (user + system, s) of the process ``argv``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}  # as installed: from byte code
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=err)
        _pid, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = code = os.waitstatus_to_exitcode(status)
        if code != 0:
            err.seek(0)
            raise AssertionError(f"{' '.join(argv)} exited {code}:\n{err.read().decode(errors='replace')}")
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime  # ru_maxrss is in KiB on Linux


def bench_startup(repeat: int) -> dict:
    """``spm validate`` of the shipped workflow as a whole process, against the baseline imports."""
    spm = [sys.executable, "-m", "spm.cli.main", "validate", "-q", str(SHIPPED)]
    baseline = [sys.executable, "-c", BASELINE_IMPORTS]
    _run_process(spm), _run_process(baseline)  # untimed: the file cache warm, the byte code written
    spm_runs, base_runs = [], []
    for _ in range(repeat):  # alternately, so that load on the machine falls on both alike
        spm_runs.append(_run_process(spm))
        base_runs.append(_run_process(baseline))
    spm_s = statistics.median(r[0] for r in spm_runs)
    base_s = statistics.median(r[0] for r in base_runs)
    return {
        "command": "spm validate -q workflows/cholecystectomy.yaml",
        "baseline": f'python -c "{BASELINE_IMPORTS}"',
        "repeat": repeat,
        "spm_median_s": spm_s,
        "spm_best_s": min(r[0] for r in spm_runs),
        "baseline_median_s": base_s,
        "baseline_best_s": min(r[0] for r in base_runs),
        "ratio": spm_s / base_s,
        "spm_cpu_median_s": statistics.median(r[2] for r in spm_runs),
        "baseline_cpu_median_s": statistics.median(r[2] for r in base_runs),
        "spm_peak_mib": max(r[1] for r in spm_runs),
        "baseline_peak_mib": max(r[1] for r in base_runs),
    }


def run(sizes: list[int], repeat: int, startup_repeat: int) -> dict:
    startup = bench_startup(startup_repeat) if startup_repeat > 0 else None
    with tempfile.TemporaryDirectory(prefix="spm-bench-") as tmp:
        directory = Path(tmp)
        warm = directory / "warmup.yaml"
        warm.write_text(generate(PHASE_SIZE, seed=1), encoding="utf-8")
        check_valid(warm, PHASE_SIZE)  # loads the plugins once, untimed
        rows = [row for n in sizes for row in bench_size(directory, n, repeat)]
    validate = {r["subtasks"]: r for r in rows if r["what"] == "validate_file"}
    goals: dict = {}
    if startup is not None:
        goals["startup_ratio"] = {"value": startup["ratio"], "max": STARTUP_RATIO_MAX, "met": startup["ratio"] <= STARTUP_RATIO_MAX}
        goals["startup_peak_mib"] = {"value": startup["spm_peak_mib"], "max": STARTUP_PEAK_MIB_MAX, "met": startup["spm_peak_mib"] <= STARTUP_PEAK_MIB_MAX}
    if TARGET_SIZE in validate:
        t = validate[TARGET_SIZE]["median_s"]
        goals["validate_10000_s"] = {"value": t, "max": TARGET_S, "met": t <= TARGET_S}
        if 1000 in validate:
            lin = t / validate[1000]["median_s"]
            goals["linearity_10000_over_1000"] = {"value": lin, "max": LINEARITY_MAX, "met": lin <= LINEARITY_MAX}
    return {
        "benchmark": "spm validate",
        "python": platform.python_version(),
        "platform": platform.platform(),
        "pyyaml": yaml.__version__,
        "gc": "enabled for the project and the baselines alike, gc.collect() before each timed call",
        "load_average": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "startup": startup,
        "sizes": rows,
        "goals": goals,
    }


# ------------------------------------------------------------------------------ output
def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]
    out = ["  ".join(h.rjust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    return out + ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in rows]


def table(report: dict) -> str:
    out = [f"spm validate benchmark (Python {report['python']}, PyYAML {report['pyyaml']}; {report['gc']}; load average {report['load_average']:.1f})", ""]
    s = report["startup"]
    if s is not None:
        out += _table(
            ["process", "median (s)", "best (s)", "CPU median (s)", "peak (MiB)"],
            [
                [s["command"], f"{s['spm_median_s']:.3f}", f"{s['spm_best_s']:.3f}", f"{s['spm_cpu_median_s']:.3f}", f"{s['spm_peak_mib']:.1f}"],
                [s["baseline"], f"{s['baseline_median_s']:.3f}", f"{s['baseline_best_s']:.3f}", f"{s['baseline_cpu_median_s']:.3f}", f"{s['baseline_peak_mib']:.1f}"],
            ],
        )
        ratio_cpu = s["spm_cpu_median_s"] / s["baseline_cpu_median_s"]
        out += [f"(N = {s['repeat']} each, alternately; wall-time ratio {s['ratio']:.2f}x, CPU-time ratio {ratio_cpu:.2f}x)", ""]
    out += _table(
        ["what", "subtasks", "file", "median (s)", "best (s)", "per subtask (us)"],
        [
            [r["what"], f"{r['subtasks']:,}", f"{r['file_bytes'] / 1024:,.1f} KiB", f"{r['median_s']:.4f}", f"{r['best_s']:.4f}", f"{r['per_subtask_us']:,.1f}"]
            for r in report["sizes"]
        ],
    )
    out += ["", "goals (issue 16):"]
    labels = {
        "startup_ratio": ("spm validate of the shipped workflow / the baseline imports", "{:.2f}x"),
        "startup_peak_mib": ("its peak memory", "{:.1f} MiB"),
        "validate_10000_s": ("10,000 subtasks validated", "{:.2f} s"),
        "linearity_10000_over_1000": ("t(10,000) / t(1,000)", "{:.1f}"),
    }
    for key, goal in report["goals"].items():
        label, fmt = labels[key]
        out.append(f"  {label}: {fmt.format(goal['value'])} (at most {fmt.format(goal['max'])}): {'PASSED' if goal['met'] else 'MISSED'}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Benchmark spm validate against the goals of issue 16.")
    ap.add_argument("--sizes", default=",".join(map(str, DEFAULT_SIZES)), help="comma-separated subtask counts (default: %(default)s)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per size (default: %(default)s)")
    ap.add_argument("--startup-repeat", type=int, default=7, help="runs of each process for start-up, 0 to skip (default: %(default)s)")
    ap.add_argument("--json-only", action="store_true", help="print only the JSON object (no table)")
    import _docs  # here, not at the top: tests load this file by path, without bench/ on sys.path

    _docs.add_docs_arguments(ap)
    argv = sys.argv[1:] if argv is None else argv
    args = ap.parse_args(argv)
    try:
        sizes = [int(s.replace("_", "")) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        ap.error("--sizes takes integers, e.g. 10,100,1000")
    if not sizes or min(sizes) < 1 or args.repeat < 1 or args.startup_repeat < 0:
        ap.error("sizes and --repeat must be positive, --startup-repeat at least 0")

    with _docs.BenchSection("validate", "validate.py", argv, args.docs, enabled=not (args.json_only or args.no_docs)):
        report = run(sizes, args.repeat, args.startup_repeat)
        if not args.json_only:
            print(table(report), file=sys.stderr)
            sys.stderr.flush()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
