"""``make fuzz``: the long fuzz campaign (issue 15). Prints JSON and a table: how many cases of each
kind it tried, how many findings of each kind (internal errors, hangs over 5 s, errors without a
real line, workflows that validated and then failed on the dry run), and the first case of each.

    python bench/fuzz.py [--workflow-cases 10000] [--cli-cases 1000] [--run-cases 1000] [--record-cases 300] [--seed 0]

The generators and the judge are :mod:`spm.testing.fuzz`, the same as the bounded suite in the
tests; here Hypothesis draws many more cases, without shrinking (a finding is printed as drawn).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, seed, settings

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from spm.testing import fuzz  # noqa: E402 - after the path is set, for a checkout that is not installed


def campaign(name: str, strategy, check, cases: int, seed_value: int, tally: dict) -> None:
    """Draw ``cases`` cases of ``strategy``; ``check(case)`` returns its findings."""
    stats = tally.setdefault(name, {"cases": 0, "findings": Counter(), "first": {}, "seconds": 0.0})
    if cases < 1:
        return
    t0 = time.perf_counter()

    @seed(seed_value)
    @settings(max_examples=cases, deadline=None, database=None, phases=[Phase.generate], suppress_health_check=list(HealthCheck))
    @given(case=strategy)
    def run(case):
        stats["cases"] += 1
        for finding in check(case):
            print(f"finding in {name}: {finding[:300]}", file=sys.stderr)
            kind = finding.split(":")[0][:60]
            stats["findings"][kind] += 1
            stats["first"].setdefault(kind, {"finding": finding[:400], "case": str(case)[:1500]})

    run()
    stats["seconds"] = round(stats["seconds"] + time.perf_counter() - t0, 1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workflow-cases", type=int, default=10_000)
    ap.add_argument("--cli-cases", type=int, default=1_000)
    ap.add_argument("--record-cases", type=int, default=300)
    ap.add_argument("--run-cases", type=int, default=1_000, help="mutations of a small workflow run on the dry run when they validate")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    scratch = Path(tempfile.mkdtemp(prefix="spm-fuzz-"))
    shutil.copytree(ROOT / "workflows" / "lib", scratch / "lib")
    files = fuzz.hostile_files(scratch / "files")
    fuzz.warm_up()
    shipped = (ROOT / "workflows" / "cholecystectomy.yaml").read_text()
    tally: dict = {}
    half = args.workflow_cases // 2
    try:
        campaign("workflow: mutated shipped", fuzz.mutated(shipped), lambda t: fuzz.validate_text(t, scratch).findings, half, args.seed, tally)
        campaign("workflow: random documents", fuzz.random_documents(), lambda t: fuzz.validate_text(t, scratch).findings, args.workflow_cases - half, args.seed, tally)
        campaign("workflow: validated, then run", fuzz.mutated(fuzz.SMALL_RUN), lambda t: _run_counted(t, scratch, tally), args.run_cases, args.seed, tally)
        commands = ("validate", "describe", "disparity", "locate", "calibrate", "report", "replay", "plugins")
        campaign("command line", fuzz.command_lines(commands, files), lambda argv: fuzz.judge(*fuzz.run_cli(argv)), args.cli_cases, args.seed, tally)
        record = _small_record(scratch)
        events = (record / "events.jsonl").read_text()
        campaign("run record", fuzz.mutated_records(events), lambda text: _report(record, text), args.record_cases, args.seed, tally)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)

    out = {k: {"cases": v["cases"], **({"ran": v["ran"]} if "ran" in v else {}), "findings": dict(v["findings"]), "seconds": v["seconds"], "first": v["first"]} for k, v in tally.items()}
    print(json.dumps(out, indent=2))
    print(f"\n{'campaign':32} {'cases':>7} {'run':>6} {'findings':>9} {'s':>7}")
    for name, v in out.items():
        print(f"{name:32} {v['cases']:7d} {v.get('ran', ''):>6} {sum(v['findings'].values()):9d} {v['seconds']:7.1f}")
    total = sum(sum(v["findings"].values()) for v in out.values())
    print(f"\n{sum(v['cases'] for v in out.values())} cases, {total} findings")
    return 1 if total else 0


def _run_counted(text: str, scratch: Path, tally: dict) -> list[str]:
    """:func:`spm.testing.fuzz.run_if_valid`, counting the cases that validated and were run."""
    outcome = fuzz.run_if_valid(text, scratch)
    tally["workflow: validated, then run"]["ran"] = tally["workflow: validated, then run"].get("ran", 0) + outcome.ran
    return outcome.findings


def _small_record(scratch: Path) -> Path:
    path = scratch / "small.yaml"
    path.write_text(fuzz.SMALL_RUN)
    code, text, _ = fuzz.run_cli(["run", str(path), "--out", str(scratch / "record"), "-q", "--seed", "1"])
    if code != 0:
        raise SystemExit(f"the small dry run did not succeed: {text}")
    return scratch / "record"


def _report(record: Path, events: str) -> list[str]:
    folder = Path(tempfile.mkdtemp(dir=record.parent))
    try:
        (folder / "events.jsonl").write_text(events)
        shutil.copy(record / "summary.json", folder / "summary.json")
        return fuzz.judge(*fuzz.run_cli(["report", str(folder)]))
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
