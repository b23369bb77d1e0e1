"""``spm sweep SPEC.yaml -o DIR``: an evaluation campaign, every sample a whole run (see
:mod:`spm.sweep`); ``spm sweep --report DIR`` rebuilds ``DIR/sweep.html``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from spm.cli.common import UsageError, counted

EXTRA_HINT = "pip install 'spm-automation[sweep]'"


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run a workflow over a distribution of scenes and parameters (a local process pool, or Ray); DIR/sweep.html")
    p.add_argument("spec", nargs="?", type=Path, metavar="SPEC", help="the sweep SPEC (YAML)")
    p.add_argument("-o", "--out", type=Path, metavar="DIR", help="the sweep folder: runs/<sample id>/, the results table, sweep.html (run again to resume)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: the cores)")
    p.add_argument("--ray", nargs="?", const="auto", metavar="ADDRESS", help="run the samples as Ray tasks on an existing cluster: auto (RAY_ADDRESS or the local one), HOST:PORT or ray://HOST:PORT")
    p.add_argument("--limit", type=int, metavar="N", help="run only the first N samples of the SPEC")
    p.add_argument("--samples", type=int, metavar="N", help="override the SPEC's samples (a different draw: another sweep)")
    p.add_argument("--report", type=Path, metavar="DIR", help="rebuild DIR/sweep.html (and the CSV/Parquet exports) from DIR's table; runs nothing")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress, only the summary")
    p.set_defaults(func=run)


def _need_extra() -> None:
    missing = []
    for module in ("pyarrow", "rich", "matplotlib"):
        try:
            __import__(module)
        except ImportError:
            missing.append(module)
    if missing:
        raise UsageError(f"spm sweep needs {', '.join(missing)}: {EXTRA_HINT}")


def run(args: argparse.Namespace) -> int:
    from spm.sweep.campaign import SweepError

    if args.report is not None:
        if args.spec is not None or args.out is not None:
            raise UsageError("--report DIR rebuilds a page and takes no SPEC or -o")
        return _report(args.report)
    if args.spec is None or args.out is None:
        raise UsageError("spm sweep SPEC -o DIR (or spm sweep --report DIR)")
    for flag, value in (("--workers", args.workers), ("--limit", args.limit), ("--samples", args.samples)):
        if value is not None and value < 1:
            raise UsageError(f"{flag} {value}: must be at least 1")
    if args.ray is not None and args.workers is not None:
        raise UsageError("--workers is for the local pool; a Ray cluster has its own CPUs (SPEC cpus_per_sample)")
    _need_extra()
    from spm.sweep.spec import SpecError, load_spec

    try:
        spec = load_spec(args.spec, samples=args.samples)
    except SpecError as exc:
        for d in exc.diagnostics:
            print(d, file=sys.stderr)
        print(f"{counted(len(exc.diagnostics), 'error')} in the SPEC; nothing was run", file=sys.stderr)
        return 2
    if spec.runs is None and not _first_variant_valid(spec):
        return 2
    executor = _executor(args, spec)
    from spm.sweep.campaign import run_sweep

    try:
        outcome = run_sweep(spec, args.out, executor, limit=args.limit, quiet=args.quiet)
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    _summary(outcome, args.out, executor.name)
    return 130 if outcome.interrupted else 0


def _executor(args, spec):
    from spm.sweep.executors import PoolExecutor, RayExecutor

    if args.ray is not None:
        try:
            import ray  # noqa: F401 - only whether Ray is installed
        except ImportError:
            raise UsageError("--ray needs Ray: pip install 'spm-automation[ray]'") from None
        return RayExecutor(args.ray, spec.model.cpus_per_sample)
    return PoolExecutor(args.workers or os.cpu_count() or 1)


def _first_variant_valid(spec) -> bool:
    """The first sample's workflow validates (else nothing runs: every sample would fail alike)."""
    import tempfile

    import yaml

    from spm.diagnostics import WorkflowError, format_loc
    from spm.plan.validate import validate_file
    from spm.plugins import get_registry
    from spm.sweep.campaign import task_of
    from spm.sweep.sample import build_variant
    from spm.sweep.sampling import draw

    first = draw(spec)[0]
    with tempfile.TemporaryDirectory(prefix="spm-sweep-") as tmp:
        doc = build_variant(task_of(spec, first, Path(tmp)), get_registry())
        path = Path(tmp) / f"sample-{first.id}.yaml"
        path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
        try:
            validate_file(path, backend=spec.model.backend)
        except WorkflowError as exc:
            print(f"spm: error: the first sample's workflow ({spec.model.workflow} with its values) is invalid:", file=sys.stderr)
            sites = _spec_sites(spec)
            for d in exc.diagnostics:
                where = _site_of(d.loc, sites)
                if where is not None:
                    loc, dotted = where
                    m = spec.mark(*loc)
                    print(f"{m.file}:{m.line}:{m.column}: error: {format_loc(loc)}: {dotted}: {d.message}", file=sys.stderr)
                else:
                    print(f"  {d.loc}: {d.message}" if d.loc else f"  {d.message}", file=sys.stderr)
            print("nothing was run", file=sys.stderr)
            return False
    return True


def _document_path(spec, dotted: str) -> str:
    """``subtasks.<id>.rest`` as the validator names it: ``procedure.phases.I.subtasks.J.rest``."""
    parts = dotted.split(".")
    if parts[0] != "subtasks" or len(parts) < 3:
        return dotted
    for i, phase in enumerate((spec.base_doc.get("procedure") or {}).get("phases") or []):
        for j, item in enumerate((phase or {}).get("subtasks") or []):
            if isinstance(item, dict) and (item.get("id") == parts[1] or (item.get("id") is None and str(item.get("use", "")).endswith("#" + parts[1]))):
                return ".".join(["procedure", "phases", str(i), "subtasks", str(j), *parts[2:]])
    return dotted


def _spec_sites(spec) -> list[tuple[tuple, str, str]]:
    """(SPEC loc, dotted path as written, as the validator names it) of every path the SPEC sets."""
    out: list[tuple[tuple, str, str]] = [(("set", k), k, _document_path(spec, k)) for k in spec.model.set]
    for name, factor in spec.model.vary.items():
        for j, dotted in enumerate(factor.paths):
            loc = ("vary", name, "path") + ((j,) if isinstance(factor.path, list) else ())
            out.append((loc, dotted, _document_path(spec, dotted)))
    return out


def _site_of(diag_loc: str, sites) -> tuple[tuple, str] | None:
    """The SPEC entry whose path leads to (or through) the problem at ``diag_loc``."""
    import re

    at = re.sub(r"\[(\d+)\]", r".\1", diag_loc or "")
    if not at:
        return None
    for loc, dotted, doc_path in sites:
        if doc_path == at or doc_path.startswith(at + ".") or at.startswith(doc_path + "."):
            return loc, dotted
    return None


def _summary(outcome, out: Path, where: str) -> None:
    from spm.sweep.page import wilson_interval

    rows = outcome.rows
    n = len(rows)
    ok = sum(bool(r.get("success")) for r in rows)
    lo, hi = wilson_interval(ok, n)
    state = "interrupted" if outcome.interrupted else "done"
    rate = f"{ok}/{n} succeeded ({ok / n:.1%}, 95 % CI {lo:.1%}-{hi:.1%})" if n else "no samples"
    print(f"sweep {state}: {rate}; {outcome.ran} run now on the {where} in {outcome.wall_s:.1f} s, {outcome.skipped} already done")
    if outcome.interrupted:
        print(f"run the same command again to resume: the {n} finished samples are kept in {out / 'table'}")
    print(f"table: {out / 'results.parquet'} ({out / 'results.csv'})")
    if outcome.page is not None:
        print(f"page: {outcome.page}")


def _report(folder: Path) -> int:
    _need_extra()
    from spm.sweep.page import build_page
    from spm.sweep.table import ResultTable

    if not (folder / "sweep.json").is_file():
        raise UsageError(f"{folder}: not a sweep folder (no sweep.json; spm sweep SPEC -o {folder} makes one)")
    ResultTable(folder).export()
    print(build_page(folder))
    return 0
