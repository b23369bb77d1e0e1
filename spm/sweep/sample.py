"""One sample, run in a worker (a pool process or a Ray task): the whole ``spm run`` of its
workflow variant, with its run record under ``DIR/runs/<sample id>/``.

In the worker: note the attempt (``DIR/attempts/<id>.jsonl``, one line per start: a rerun after a
worker died is counted there), clear the sample's folder, write ``workflow.yaml`` (the variant)
and ``sample.json`` (its values), validate it, run it with the engine (one OpenCV thread: one CPU
per sample), build its ``report.html``, call the SPEC's measures, and return one row of the
results table. Nothing here writes the table: the parent does, as rows come back.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import socket
import time
import traceback
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from spm.diagnostics import Diagnostic, WorkflowError, format_loc

WORKFLOW_NAME = "workflow.yaml"


def call_params(fn, with_: dict, values: dict[str, Any]):
    """``fn.Params`` validated from ``with_`` with every ``$name`` replaced by its sampled value.
    Raises KeyError (an unknown ``$name``) or :class:`WorkflowError` (the params' problems)."""
    from pydantic import ValidationError

    from spm.sweep.variant import substitute

    data = substitute(with_, values)
    try:
        return fn.Params.model_validate(data, strict=False)
    except ValidationError as exc:
        raise WorkflowError([Diagnostic.at(None, format_loc(e["loc"]), e["msg"]) for e in exc.errors(include_url=False)]) from None


def build_variant(task: dict, registry) -> dict:
    """The sample's workflow document: ``set``, then the factors at their paths, then ``derive``."""
    from spm.sweep.variant import absolute_references, set_path

    doc = copy.deepcopy(task["base_doc"])
    values = task["values"]
    for dotted, value in task["set"].items():
        set_path(doc, dotted, value)
    for name, paths in task["paths"].items():
        for dotted in paths:
            set_path(doc, dotted, values[name])
    for call in task["derive"]:
        fn = registry.get("sweep_function", call["fn"])
        params = call_params(fn, call["with"], values)
        for dotted, value in fn.derive(copy.deepcopy(doc), params).items():
            set_path(doc, dotted, value)
    return absolute_references(doc, Path(task["workflow"]).parent)


def note_attempt(sweep_dir: Path, sample_id: str) -> int:
    """Append this start to ``attempts/<id>.jsonl``; returns how many starts there have been."""
    folder = sweep_dir / "attempts"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{sample_id}.jsonl"
    line = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": datetime.now(UTC).isoformat(timespec="milliseconds")})
    with path.open("a", encoding="utf-8") as fh:
        fh.write(line + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    return len(path.read_text(encoding="utf-8").splitlines())


def attempts_of(sweep_dir: Path, sample_id: str) -> list[dict]:
    path = sweep_dir / "attempts" / f"{sample_id}.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def base_row(task: dict) -> dict:
    return {"sample_id": task["id"], "index": task["index"], "seed": task["seed"], **task["values"]}


def run_sample(task: dict) -> dict:
    """Run one sample (see the module doc); never raises for a problem of the sample itself: an
    invalid variant is status ``invalid``, a bug in a measure or the engine status ``error``."""
    import cv2
    import yaml

    from spm.plugins import get_registry

    cv2.setNumThreads(1)
    if task.get("mode") == "replay":
        from spm.sweep.replay_sample import run_replay_sample

        return run_replay_sample(task)
    t_start = time.perf_counter()
    sweep_dir = Path(task["dir"])
    attempts = note_attempt(sweep_dir, task["id"])
    run_dir = sweep_dir / "runs" / task["id"]
    if run_dir.exists():
        shutil.rmtree(run_dir)  # a previous attempt's partial record
    run_dir.mkdir(parents=True)
    row = base_row(task)
    row.update(attempts=attempts, worker=f"{socket.gethostname()}:{os.getpid()}", run_dir=f"runs/{task['id']}")
    registry = get_registry()
    try:
        doc = build_variant(task, registry)
    except Exception as exc:  # noqa: BLE001 - a derive function that fails on this sample's values
        return _finish(row, t_start, status="invalid", reason=f"building the variant: {type(exc).__name__}: {exc}", exit_code=2)
    (run_dir / WORKFLOW_NAME).write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    sample = {"sample_id": task["id"], "index": task["index"], "seed": task["seed"], "values": task["values"], "spec": task["spec"]}
    (run_dir / "sample.json").write_text(json.dumps(sample, indent=1), encoding="utf-8")
    try:
        return _run(task, row, run_dir, registry, t_start)
    except Exception as exc:  # noqa: BLE001 - recorded in the table; the sweep goes on
        return _finish(row, t_start, status="error", reason=f"internal error: {type(exc).__name__}: {exc}", exit_code=3, error=traceback.format_exc()[-2000:])


def _run(task: dict, row: dict, run_dir: Path, registry, t_start: float) -> dict:
    from spm.plan.validate import validate_file
    from spm.run.engine import Engine

    t0 = time.perf_counter()
    try:
        wf = validate_file(run_dir / WORKFLOW_NAME, backend=task["backend"])
    except WorkflowError as exc:
        first = "; ".join(f"{d.loc}: {d.message}" for d in exc.diagnostics[:3])
        return _finish(row, t_start, status="invalid", reason=first[:500], exit_code=2, validate_s=time.perf_counter() - t0)
    t1 = time.perf_counter()
    measures = []
    for call in task["measure"]:
        fn = registry.get("sweep_function", call["fn"])
        measures.append((fn, call_params(fn, call["with"], task["values"])))
    engine = Engine(wf, run_dir, seed=task["seed"])
    states = []
    for fn, params in measures:
        state = fn.start(engine, params)
        states.append(state)
        if callable(state):
            engine.listeners.append(state)
    c0 = time.process_time()
    result = engine.run()
    cpu = time.process_time() - c0
    t2 = time.perf_counter()
    bad = next((r for r in result.results if r.status not in ("succeeded", "skipped")), None)
    row.update(
        status=result.status,
        reason=result.reason,
        exit_code=result.exit_code,
        success=result.exit_code == 0 and result.status == "succeeded",
        failed_subtask=bad.id if bad else None,
        iterations=sum(r.iterations for r in result.results),
        sim_s=round(sum(r.duration_s for r in result.results), 4),
        validate_s=round(t1 - t0, 4),
        run_s=round(t2 - t1, 4),
        cpu_s=round(cpu, 4),
    )
    for (fn, params), state in zip(measures, states):
        row.update(fn.finish(state, engine, result, params))
    if task.get("reports", True):
        from spm.report import build_report

        try:
            build_report(run_dir, on_warning=lambda message: None)
            row["report"] = f"runs/{task['id']}/report.html"
        except Exception:  # noqa: BLE001 - the run stands; spm report DIR/runs/<id> rebuilds it
            row["report"] = None
    return _finish(row, t_start)


def _finish(row: dict, t_start: float, **fields) -> dict:
    row.update(fields)
    row.setdefault("success", False)
    if "validate_s" in row:
        row["validate_s"] = round(row["validate_s"], 4)
    row["wall_s"] = round(time.perf_counter() - t_start, 4)
    row["finished_at"] = datetime.now(UTC).isoformat(timespec="milliseconds")
    return row
