"""``run_sweep``: draw the samples, skip those already in the table, run the rest on an executor,
append every row as it arrives, then export the table and write ``sweep.html``.

``DIR/sweep.json`` names the sweep (the SPEC's key, see :attr:`spm.sweep.spec.Spec.key`) and
keeps what the page needs; a folder holding another sweep is refused rather than mixed.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from spm.sweep.sampling import Sample, draw
from spm.sweep.spec import Spec
from spm.sweep.table import ResultTable

META = "sweep.json"


class SweepError(Exception):
    """The sweep cannot start (a folder of another sweep, a missing extra); exit 2."""


@dataclass
class SweepOutcome:
    total: int
    skipped: int
    ran: int
    interrupted: bool
    wall_s: float
    rows: list[dict]
    page: Path | None


def meta_of(spec: Spec, total: int) -> dict:
    m = spec.model
    return {
        "key": spec.key,
        "spec": str(spec.path.resolve()),
        "workflow": str(spec.workflow_path),
        "backend": m.backend,
        "seed": m.seed,
        "samples_in_spec": total,
        "factors": {
            **({"run": {"kind": "replayed run", "paths": [], "numeric": False}} if spec.runs else {}),
            **{name: {"kind": f.kind, "paths": f.paths, "numeric": f.kind in ("uniform", "log_uniform", "normal", "integers") and not f.shape} for name, f in m.vary.items()},
        },
        "mode": "replay" if spec.runs else "run",
        "report": m.report.model_dump(),
        "measures": [c.fn for c in m.measure],
    }


def claim_folder(out: Path, meta: dict) -> None:
    """Make ``out`` this sweep's folder, or refuse one that holds another sweep."""
    path = out / META
    if path.is_file():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise SweepError(f"{path}: unreadable ({exc}); choose another -o") from None
        if old.get("key") != meta["key"]:
            raise SweepError(
                f"{out} holds the results of another sweep (SPEC {old.get('spec')}, key {old.get('key')}; this one is {meta['key']}): "
                "the SPEC or its workflow changed. Choose another -o, or delete the folder to start again"
            )
        meta = {**old, **meta, "created": old.get("created")}
    elif out.exists() and any(p.name != META for p in out.iterdir()):
        raise SweepError(f"{out} already holds files that are not a sweep's; choose another -o")
    out.mkdir(parents=True, exist_ok=True)
    meta.setdefault("created", datetime.now(UTC).isoformat(timespec="seconds"))
    tmp = path.with_name(META + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def task_of(spec: Spec, sample: Sample, out: Path, reports: bool = True) -> dict:
    """What a worker needs to run ``sample``: plain, picklable data."""
    m = spec.model
    return {
        "dir": str(out.resolve()),
        "id": sample.id,
        "index": sample.index,
        "values": sample.values,
        "seed": sample.seed,
        "workflow": str(spec.workflow_path),
        "base_doc": spec.base_doc,
        "set": m.set,
        "paths": {name: f.paths for name, f in m.vary.items() if f.paths},
        "derive": [{"fn": c.fn, "with": c.with_} for c in m.derive],
        "measure": [{"fn": c.fn, "with": c.with_} for c in m.measure],
        "backend": m.backend,
        "spec": str(spec.path.resolve()),
        "reports": reports,
        "mode": "replay" if spec.runs else "run",
    }


def run_sweep(spec: Spec, out: Path, executor, limit: int | None = None, quiet: bool = False, on_row=None, reports: bool = True) -> SweepOutcome:
    """Run the samples of ``spec`` not yet in ``out``'s table (the first ``limit`` only, if given;
    ``reports`` False: no ``report.html`` per run, ``spm report DIR/runs/<id>`` builds one later)."""
    from spm.sweep.progress import SweepProgress

    out = Path(out)
    samples = draw(spec)
    total = len(samples)
    if hasattr(executor, "connect"):
        executor.connect()  # before the folder is made: a cluster that cannot be joined leaves nothing
    claim_folder(out, meta_of(spec, total))
    wanted = samples[:limit] if limit is not None else samples
    table = ResultTable(out)
    done = table.done_ids()
    todo = [s for s in wanted if s.id not in done]
    skipped = len(wanted) - len(todo)
    t0 = time.monotonic()
    interrupted = False
    ran = 0
    progress = SweepProgress(len(wanted), skipped, executor.slots, quiet=quiet)
    if not quiet and skipped:
        progress.console.print(f"{skipped} of {len(wanted)} samples already in {out / 'table'}: skipped")

    def record(row: dict) -> None:
        nonlocal ran
        table.append(row)
        ran += 1
        progress.finished(row)
        if on_row is not None:
            on_row(row)

    try:
        if todo:
            executor.run([task_of(spec, s, out, reports) for s in todo], record)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        progress.close()
    wall = time.monotonic() - t0
    from spm.sweep.page import build_page

    table.export()
    try:
        page = build_page(out)
    except Exception as exc:  # noqa: BLE001 - the results stand; the page can be built again
        import sys

        print(f"spm: warning: {out / 'sweep.html'} was not written: {type(exc).__name__}: {exc}; build it with `spm sweep --report {out}`", file=sys.stderr)
        page = None
    rows = [r for r in table.rows() if r["sample_id"] in {s.id for s in wanted}]
    return SweepOutcome(len(wanted), skipped, ran, interrupted, wall, rows, page)
