"""One sample of a replay sweep (a SPEC with ``replay:``), in a worker: the kept stereo pairs of one
run record re-run through its subtask's perception with the sample's parameters, as ``spm replay``
does; the row counts the decisions and where they changed. ``success`` is "no decision changed"."""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
from pathlib import Path

from spm.sweep.sample import _finish, base_row, note_attempt


def overrides_of(task: dict) -> dict:
    """The perception overrides of the sample: ``set``, then every factor at its paths."""
    from spm.sweep.variant import set_path

    doc: dict = {}
    for dotted, value in task["set"].items():
        set_path(doc, dotted, value)
    for name, paths in task["paths"].items():
        for dotted in paths:
            set_path(doc, dotted, task["values"][name])
    return doc


def run_replay_sample(task: dict) -> dict:
    from spm.cli.replay_cmd import subtask_types
    from spm.plugins import get_registry

    t_start = time.perf_counter()
    sweep_dir = Path(task["dir"])
    attempts = note_attempt(sweep_dir, task["id"])
    out = sweep_dir / "runs" / task["id"]
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    row = base_row(task)
    row.update(attempts=attempts, worker=f"{socket.gethostname()}:{os.getpid()}", run_dir=f"runs/{task['id']}")
    run = Path(task["values"]["run"])
    events = [json.loads(line) for line in (run / "events.jsonl").read_text(encoding="utf-8").splitlines() if line.strip().startswith("{")]
    types = subtask_types(events)
    subs = list(dict.fromkeys(e.get("subtask") for e in events if e.get("type") == "perception" and e.get("stereo_pair")))
    overrides = overrides_of(task)
    registry = get_registry()
    results: list[dict] = []
    try:
        for sub in subs:
            plugin = registry.subtask(types.get(sub) or "")
            replay = getattr(plugin, "replay", None)
            if replay is None:
                return _finish(row, t_start, status="invalid", reason=f"subtask {sub}: its plugin cannot replay perception", exit_code=2)
            results += replay(run, events, sub, overrides)
    except ValueError as exc:
        return _finish(row, t_start, status="invalid", reason=str(exc)[:500], exit_code=2)
    (out / "replay.json").write_text(json.dumps({"run_dir": str(run), "overrides": overrides, "iterations": results}, indent=1), encoding="utf-8")
    changed = [r for r in results if r["changed"]]
    last = results[-1] if results else None
    row.update(
        status="changed" if changed else "unchanged" if results else "invalid",
        reason=None if results else "the record keeps no stereo pair of a perception decision",
        exit_code=0 if results else 2,
        success=bool(results) and not changed,
        decisions=len(results),
        changed=len(changed),
        changed_status=sum("status" in r["changed"] for r in results),
        changed_target=sum("target_px" in r["changed"] for r in results),
        refused_recorded=sum(r["recorded"]["status"] != "ok" for r in results),
        refused_replayed=sum(r["replayed"]["status"] != "ok" for r in results),
        exposed_recorded=last["recorded"]["exposed"] if last else None,
        exposed_replayed=last["replayed"]["exposed"] if last else None,
        iterations=len(results),
    )
    return _finish(row, t_start)
