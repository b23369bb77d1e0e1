"""``spm replay RUN_DIR [--params PARAMS.yaml] [-o OUT]``: re-run perception on the stereo pairs
a run record kept (``setup.record.images``), with the recorded parameters or new ones, and say
per iteration where the decision (status, target, exposure, refusal) changes.

The subtask plugin does the replay (a ``replay(run_dir, events, subtask, overrides)`` method:
the blunt dissection has one); the command finds the subtasks with kept pairs from the record,
writes ``OUT/replay.json`` and ``OUT/replay.html`` (OUT default ``RUN_DIR/replay``) and prints a
summary (``--json``: the JSON). Exit 0 whether or not decisions changed; 2 for a record that
cannot be replayed or invalid params.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from spm.cli.common import UsageError, counted, print_json


def add_parser(sub) -> None:
    p = sub.add_parser("replay", help="re-run perception on a run record's kept stereo pairs, with its own or new parameters; where decisions change")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run record folder (spm run --out, or DIR/runs/<id> of a sweep)")
    p.add_argument("--params", type=Path, metavar="PARAMS.yaml", help="overrides of the subtask's perception params (e.g. profile: {target_in_group: centre}); default: as recorded")
    p.add_argument("--subtask", help="only this subtask (default: every subtask with kept pairs)")
    p.add_argument("-o", "--out", type=Path, metavar="OUT", help="folder for replay.json and replay.html (default RUN_DIR/replay)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def read_events(run_dir: Path) -> list[dict]:
    path = run_dir / "events.jsonl"
    if not path.is_file():
        raise UsageError(f"{run_dir}: not a run record (no events.jsonl)")
    events = []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            events.append(json.loads(line))
        except ValueError:
            print(f"spm: warning: {path}:{i}: not a JSON event (a cut line?): skipped", file=sys.stderr)
    return events


def read_overrides(path: Path | None) -> dict | None:
    if path is None:
        return None
    import yaml

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"--params {path}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}:{mark.column + 1}" if mark is not None else ""
        raise UsageError(f"{path}{where}: not YAML: {getattr(exc, 'problem', exc)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UsageError(f"{path}: must be a mapping of perception params (e.g. profile: {{target_in_group: centre}})")
    return data


def subtask_types(events: list[dict]) -> dict[str, str]:
    start = next((e for e in events if e.get("type") == "run_start"), None)
    out = {}
    for ph in (start or {}).get("phases") or []:
        for s in ph.get("subtasks") or []:
            out[s.get("id")] = s.get("type")
    return out


def run(args: argparse.Namespace) -> int:
    from spm.plugins import get_registry

    run_dir = args.run_dir
    events = read_events(run_dir)
    overrides = read_overrides(args.params)
    types = subtask_types(events)
    with_pairs = list(dict.fromkeys(s for e in events if e.get("type") == "perception" and e.get("stereo_pair") and isinstance(s := e.get("subtask"), str)))
    if args.subtask is not None:
        if args.subtask not in types:
            raise UsageError(f"--subtask {args.subtask}: not a subtask of the record ({', '.join(types) or 'none'})")
        with_pairs = [s for s in with_pairs if s == args.subtask]
    if not with_pairs:
        raise UsageError(f"{run_dir}: the record keeps no stereo pair of a perception decision (setup.record.images was none, or no perception ran)")
    registry = get_registry()
    results = []
    for sub in with_pairs:
        plugin = registry.subtask(types.get(sub) or "")
        replay = getattr(plugin, "replay", None)
        if replay is None:
            raise UsageError(f"subtask {sub} ({types.get(sub)}): its plugin cannot replay perception (no replay method)")
        try:
            results += replay(run_dir, events, sub, overrides)
        except ValueError as exc:
            where = f"{args.params}: " if args.params is not None and "params" in str(exc) else ""
            raise UsageError(f"{where}{exc}") from None
    changed = [r for r in results if r["changed"]]
    doc = {"run_dir": str(run_dir), "params": str(args.params) if args.params else None, "overrides": overrides, "decisions": len(results), "changed": len(changed), "iterations": results}
    out = args.out or run_dir / "replay"
    out.mkdir(parents=True, exist_ok=True)
    _write(out / "replay.json", json.dumps(doc, indent=1) + "\n")
    _write(out / "replay.html", page(doc))
    if args.json:
        print_json(doc)
        return 0
    print(f"{counted(len(results), 'decision')} replayed ({'with ' + str(args.params) if args.params else 'with the recorded params'}): {len(changed)} changed")
    for r in changed:
        diffs = ", ".join(f"{k} {r['recorded'][k]!r} -> {r['replayed'][k]!r}" for k in r["changed"])
        print(f"  {r['subtask']} iteration {(r['iteration'] or 0) + 1}: {diffs}")
    print(f"replay: {out / 'replay.json'}, {out / 'replay.html'}")
    return 0


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def page(doc: dict) -> str:
    """The replay as one self-contained page: a row per decision, changed fields marked."""
    from spm.report import fmt
    from spm.report.fmt import esc
    from spm.report.html import CSS

    fields = ("status", "target_px", "target_group", "exposed", "exposure_fraction", "confidence", "reason")
    head = "<tr><th>subtask</th><th>iteration</th>" + "".join(f"<th>{f}</th>" for f in fields) + "</tr>"
    rows = []
    for r in doc["iterations"]:
        cells = [f"<td>{esc(r['subtask'])}</td>", f"<td>{(r['iteration'] or 0) + 1}</td>"]
        for f in fields:
            a, b = r["recorded"][f], r["replayed"][f]
            if f in r["changed"]:
                cells.append(f'<td class="st-failed">{esc(fmt.value(a, 80))} → <b>{esc(fmt.value(b, 80))}</b></td>')
            else:
                cells.append(f'<td class="small">{esc(fmt.value(a, 80))}</td>')
        rows.append("<tr>" + "".join(cells) + "</tr>")
    params = esc(doc["params"] or "the recorded params")
    summary = f"{doc['decisions']} decisions replayed with {params}: <b>{doc['changed']} changed</b>"
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>Replay: {esc(doc['run_dir'])}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n"
        f"<h1>Replay of {esc(doc['run_dir'])}</h1><p>{summary}. A changed field shows recorded → replayed.</p>"
        f"<p class=\"muted\">overrides: {esc(json.dumps(doc['overrides']))}</p>"
        f'<div class="scroll"><table class="grid small">{head}{"".join(rows)}</table></div>\n</main>\n</body>\n</html>\n'
    )
