"""Executors of ``spm sweep``: the same sweep of dry-run samples on a local process pool of 1 and
of 2 workers and on a local Ray cluster of 2 CPUs, in one run.

What it measures
    N samples (default 48) of the Calot workflow on 320 x 240 images with ``--iterations`` (16)
    dissection iterations each (the tests' small SPEC, ``tests/sweep_support.py``): about 1.5 s
    of one CPU per sample (a sample of ``make sweep`` takes several, so fixed per-sample costs
    weigh more here than in a campaign; 4 iterations gave 0.5 s samples). A sample runs on one
    CPU (``cv2.setNumThreads(1)``, its PNGs encoded one after the other), the CPU the pool slot
    or Ray's ``num_cpus`` reserved for it. Each executor runs the same samples into a fresh folder through
    :func:`spm.sweep.campaign.run_sweep` (no page, no report per run: ``reports`` off, so the
    samples measure the engine, not the HTML).

    * throughput: samples per minute, N / the executor's wall time (from submitting the first
      sample to the last row written; the Ray figure includes connecting to the running cluster,
      not ``ray start``);
    * per-sample overhead: (wall time x slots - the sum of the samples' own wall time in their
      workers) / N: what scheduling, worker start-up (imports), result collection and idle slots
      at the end cost each sample;
    * ``ray start`` itself, once.

    The executors take turns: ``--rounds`` R (default 3) rounds, each of N / R samples of its own
    (the SPEC's seed differs per round), every executor running the same samples in a round, the
    order of the executors turned by one each round. This VM's speed drifts by a fifth over a few
    minutes (a sample's own CPU time moved from 1.19 to 1.54 s between two executors run one after
    the other); taking turns spreads the drift over all of them, where running each once in a row
    put it on whichever ran last. The Ray cluster is up for the whole run, so its idle daemons
    share the machine with every executor alike. The figures are totals over the rounds; the
    ratios of each round are printed too.

    Goals (printed met/missed): 2 workers >= 1.8 x the throughput of 1; Ray >= 0.9 x the pool at
    the same 2 workers; per-sample overhead <= 0.5 s. The machine's load is printed too: on 2
    shared cores other jobs take CPU from the 2-worker and Ray runs.

How to run
    .venv/bin/python bench/sweep.py               # table on stderr (and in docs/benchmarks.md), JSON on stdout
    .venv/bin/python bench/sweep.py -n 8 --no-ray --no-docs   # a quick look, docs/benchmarks.md left as it is

The exit code is 0 whether or not the goals are met (a benchmark, not a test).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / "tests"))
import _common  # noqa: E402 - the benchmarks' helpers, after the path is set
import _docs  # noqa: E402 - as above
from sweep_support import write_spec  # noqa: E402 - the tests' small SPEC

GOAL_SCALING = 1.8
GOAL_RAY = 0.9
GOAL_OVERHEAD_S = 0.5


def measure(spec, executor, folder: Path) -> dict:
    from spm.sweep.campaign import run_sweep

    t0 = time.perf_counter()
    outcome = run_sweep(spec, folder, executor, quiet=True, reports=False)
    wall_total = time.perf_counter() - t0
    rows = outcome.rows
    n = len(rows)
    work = sum(r["wall_s"] for r in rows)
    slots = executor.slots
    wall = outcome.wall_s
    return {
        "executor": executor.name,
        "slots": slots,
        "samples": n,
        "succeeded": sum(bool(r.get("success")) for r in rows),
        "wall_s": round(wall, 3),
        "wall_with_export_and_page_s": round(wall_total, 3),
        "throughput_per_min": round(n / wall * 60.0, 3),
        "sample_wall_s_mean": round(work / n, 3),
        "sample_cpu_s_mean": round(sum(r.get("cpu_s") or 0.0 for r in rows) / n, 3),
        "overhead_per_sample_s": round((wall * slots - work) / n, 3),
        "crashed": sum(r.get("status") == "crashed" for r in rows),
    }


class LocalRay:
    """``ray start --head`` on 127.0.0.1 with 2 CPUs and a token of its own; ``stop()`` runs ``ray stop``."""

    def __init__(self):
        self.folder = Path(tempfile.mkdtemp(prefix="spmray"))
        token = self.folder / "auth_token"
        token.write_text(secrets.token_hex(32))
        os.environ.update(RAY_AUTH_TOKEN_PATH=str(token), RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_USAGE_STATS_ENABLED="0")
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.ray = str(Path(sys.executable).with_name("ray"))
        t0 = time.perf_counter()
        command = [self.ray, "start", "--head", "--port", str(self.port), "--num-cpus", "2", "--node-ip-address", "127.0.0.1",
                   "--include-dashboard=false", "--disable-usage-stats", "--temp-dir", str(self.folder / "ray")]
        done = subprocess.run(command, capture_output=True, text=True, timeout=300)
        self.start_s = time.perf_counter() - t0
        if done.returncode != 0:
            self.stop()
            raise RuntimeError(f"ray start failed: {done.stderr[-1500:]}")
        self.address = f"127.0.0.1:{self.port}"

    def stop(self) -> None:
        subprocess.run([self.ray, "stop", "--force"], capture_output=True, text=True, timeout=120)
        shutil.rmtree(self.folder, ignore_errors=True)


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not a positive integer")
    return value


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-n", "--samples", type=_positive_int, default=48)
    ap.add_argument("--iterations", type=int, default=16, help="dissection iterations per sample (max_iterations)")
    ap.add_argument("--rounds", type=_positive_int, default=3, help="rounds the executors take in turns, each of samples / rounds samples")
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--json-only", action="store_true")
    _docs.add_docs_arguments(ap)
    argv = sys.argv[1:] if argv is None else argv
    args = ap.parse_args(argv)
    with _docs.BenchSection("sweep", "sweep.py", argv, args.docs, enabled=not (args.json_only or args.no_docs)):
        report = measure_and_print(args)
    json.dump(report, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


def measure_and_print(args: argparse.Namespace) -> dict:
    """Time the pool of 1 and 2 workers and Ray in turns; print the table on stderr unless
    ``--json-only``; the report."""
    from spm.sweep.executors import PoolExecutor, RayExecutor
    from spm.sweep.spec import load_spec

    work = Path(tempfile.mkdtemp(prefix="spm-bench-sweep-"))
    runs: dict[str, list[dict]] = {"pool_1": [], "pool_2": []}
    load = {"before": os.getloadavg()}
    cluster = None
    per_round = max(1, args.samples // args.rounds)
    try:
        executors = {"pool_1": lambda: PoolExecutor(1), "pool_2": lambda: PoolExecutor(2)}
        if not args.no_ray:
            cluster = LocalRay()
            runs["ray_2"] = []
            address = cluster.address
            executors["ray_2"] = lambda: RayExecutor(address, 1.0)
        names = list(executors)
        for k in range(args.rounds):
            (work / f"round{k}").mkdir()
            spec = load_spec(write_spec(work / f"round{k}", samples=per_round, seed=11 + k, iterations=args.iterations))
            for name in names[k % len(names):] + names[: k % len(names)]:
                runs[name].append(measure(spec, executors[name](), work / f"round{k}" / name))
                if not args.json_only:
                    _docs.progress(f"  round {k + 1}/{args.rounds}, {name}: {runs[name][-1]}")
    finally:
        if cluster is not None:
            cluster.stop()
        shutil.rmtree(work, ignore_errors=True)
    load["after"] = os.getloadavg()
    results = {name: combined(r) for name, r in runs.items()}
    if cluster is not None:
        results["ray_2"]["ray_start_s"] = round(cluster.start_s, 2)
    goals, rounds = judge(results, runs)
    if not args.json_only:
        print_table(args, results, goals, rounds, load)
    config = {"samples": per_round * args.rounds, "rounds": args.rounds, "iterations": args.iterations, "python": platform.python_version(),
              "cpus": os.cpu_count(), "load_average": load}
    return {"config": config, "results": results, "rounds": rounds, "goals": goals}


def combined(runs: list[dict]) -> dict:
    """One executor's rounds as one figure: totals of samples and wall time, means per sample."""
    n = sum(r["samples"] for r in runs)
    wall = sum(r["wall_s"] for r in runs)
    work = sum(r["sample_wall_s_mean"] * r["samples"] for r in runs)
    slots = runs[0]["slots"]
    return {
        "executor": runs[0]["executor"],
        "slots": slots,
        "samples": n,
        "succeeded": sum(r["succeeded"] for r in runs),
        "wall_s": round(wall, 3),
        "throughput_per_min": round(n / wall * 60.0, 3),
        "sample_wall_s_mean": round(work / n, 3),
        "sample_cpu_s_mean": round(sum(r["sample_cpu_s_mean"] * r["samples"] for r in runs) / n, 3),
        "overhead_per_sample_s": round((wall * slots - work) / n, 3),
        "crashed": sum(r["crashed"] for r in runs),
    }


def judge(results: dict[str, dict], runs: dict[str, list[dict]]) -> tuple[list[dict], dict[str, list[float]]]:
    """The goals on the totals, and the two ratios of each round."""
    p1, p2 = results["pool_1"], results["pool_2"]
    scaling = p2["throughput_per_min"] / p1["throughput_per_min"]
    rounds = {"scaling": [round(b["throughput_per_min"] / a["throughput_per_min"], 3) for a, b in zip(runs["pool_1"], runs["pool_2"], strict=True)]}
    goals = [
        {"goal": f"2 workers >= {GOAL_SCALING}x the throughput of 1", "value": f"{scaling:.2f}x", "met": scaling >= GOAL_SCALING},
        {
            "goal": f"per-sample overhead <= {GOAL_OVERHEAD_S} s", "value": ", ".join(f"{k} {v['overhead_per_sample_s']:.3f} s" for k, v in results.items()),
            "met": all(v["overhead_per_sample_s"] <= GOAL_OVERHEAD_S for v in results.values()),
        },
    ]
    if "ray_2" in results:
        ratio = results["ray_2"]["throughput_per_min"] / p2["throughput_per_min"]
        rounds["ray_vs_pool"] = [round(b["throughput_per_min"] / a["throughput_per_min"], 3) for a, b in zip(runs["pool_2"], runs["ray_2"], strict=True)]
        goals.insert(1, {"goal": f"Ray >= {GOAL_RAY}x the pool's throughput at 2 workers", "value": f"{ratio:.2f}x", "met": ratio >= GOAL_RAY})
    return goals, rounds


def print_table(args: argparse.Namespace, results: dict[str, dict], goals: list[dict], rounds: dict[str, list[float]], load: dict) -> None:
    n = results["pool_1"]["samples"]
    _common.table(
        f"spm sweep executors: {n} dry-run samples (320x240, {args.iterations} iterations) in {args.rounds} rounds taken in turns; "
        f"load average {load['before'][0]:.1f} -> {load['after'][0]:.1f} on {os.cpu_count()} cores",
        ["executor", "slots", "wall s", "samples/min", "sample wall s", "sample cpu s", "overhead s/sample", "succeeded"],
        [[v["executor"], v["slots"], v["wall_s"], v["throughput_per_min"], v["sample_wall_s_mean"], v["sample_cpu_s_mean"], v["overhead_per_sample_s"],
          f"{v['succeeded']}/{v['samples']}"] for v in results.values()],
        sys.stderr,
        digits=3,
    )
    if "ray_2" in results:
        print(f"ray start: {results['ray_2']['ray_start_s']} s (once, not in the Ray figures)", file=sys.stderr)
    print("per round: 2 workers / 1: " + ", ".join(f"{v:.2f}x" for v in rounds["scaling"])
          + ("; Ray / pool of 2: " + ", ".join(f"{v:.2f}x" for v in rounds["ray_vs_pool"]) if "ray_vs_pool" in rounds else ""), file=sys.stderr)
    for g in goals:
        print(f"  [{'met' if g['met'] else 'MISSED'}] {g['goal']}: {g['value']}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
