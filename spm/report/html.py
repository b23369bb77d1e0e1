"""The page: header (procedure, backend, seed, status, durations, run strip), the SPM hierarchy
with every subtask's status, the operator's actions (a console run), then a section per subtask
that left more than its status. One HTML
file with its CSS inline, no script, no external resource."""

from __future__ import annotations

from collections import Counter

from spm import __version__
from spm.report import fmt, operator_actions
from spm.report.fmt import esc
from spm.report.model import Run, Subtask
from spm.report.operator_actions import operator_section
from spm.report.sections import Page, event_logs, incident_list, subtask_section
from spm.report.timeline import STATUS_COLOURS, Marker, Segment, strip_svg

CSS = """
:root { --fg: #1d1d1f; --muted: #666; --line: #ddd; }
* { box-sizing: border-box; }
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: var(--fg); margin: 0; background: #fafafa; }
main { max-width: 1240px; margin: 0 auto; padding: 20px 28px 40px; background: #fff; }
h1 { font-size: 22px; margin: 0 0 2px; } h2 { font-size: 18px; margin: 28px 0 8px; border-bottom: 2px solid #333; padding-bottom: 3px; }
h3 { font-size: 16px; margin: 0 0 4px; } h4 { font-size: 14px; margin: 16px 0 6px; } h5 { font-size: 13px; margin: 0 0 4px; }
p { margin: 4px 0; } .muted { color: var(--muted); font-weight: normal; } .small { font-size: 12px; }
table { border-collapse: collapse; } .grid td, .grid th { border: 1px solid var(--line); padding: 3px 7px; vertical-align: top; text-align: left; }
.grid th { background: #f2f2f2; font-weight: 600; } .grid.small td, .grid.small th { font-size: 12px; padding: 2px 5px; }
table.facts td { padding: 2px 14px 2px 0; vertical-align: top; } table.facts td:first-child { color: var(--muted); white-space: nowrap; }
.badge { display: inline-block; padding: 0 8px; border-radius: 10px; font-size: 12px; font-weight: 600; border: 1px solid; vertical-align: 1px; }
.st-succeeded { background: #dcf5e3; color: #1b5e20; border-color: #8fd19e; }
.st-failed { background: #fde0e0; color: #b71c1c; border-color: #f0a0a0; }
.st-aborted { background: #ffe8d1; color: #a33a00; border-color: #f5b77f; }
.st-refused { background: #efe2f8; color: #5e1a8a; border-color: #c9a3e3; }
.st-skipped { background: #eeeeee; color: #555; border-color: #c8c8c8; }
.st-other { background: #fff3c4; color: #6d5200; border-color: #e6cf73; }
.reason { padding: 4px 8px; border-left: 3px solid #bbb; background: #f7f7f7; }
.st-text-failed { border-color: #c62828; } .st-text-aborted { border-color: #e65100; } .st-text-refused { border-color: #6a1b9a; } .st-text-other { border-color: #c9a400; }
.spm td.phase { background: #eef2f7; font-weight: 600; } .spm td.indent { padding-left: 22px; } .spm td.reasoncell { max-width: 420px; }
section.subtask { border: 1px solid var(--line); border-radius: 6px; padding: 12px 16px; margin: 14px 0; }
svg.strip { display: block; max-width: 1000px; margin: 2px 0; }
.chips { line-height: 1.9; } .chip { display: inline-block; margin-right: 12px; font-size: 12px; white-space: nowrap; }
.chip i { display: inline-block; width: 11px; height: 11px; border-radius: 2px; margin-right: 4px; vertical-align: -1px; }
.tag { display: inline-block; padding: 0 6px; border-radius: 3px; background: #e8e8e8; font-size: 12px; }
.tag-fault, .tag-bad { background: #c62828; color: #fff; } .tag-safe_stop { background: #ef6c00; color: #fff; } .tag-ok { background: #2e7d32; color: #fff; }
ul.incidents { margin: 4px 0; padding-left: 20px; } ul.incidents li { margin: 3px 0; }
.warnings { background: #fff8e1; border: 1px solid #f0c36d; padding: 6px 12px; margin: 10px 0; } .warnings li { font-family: ui-monospace, monospace; font-size: 12px; }
.note { background: #e8f1fb; border: 1px solid #a9c8ec; padding: 5px 10px; }
.group { border-top: 1px solid var(--line); padding: 8px 0 4px; }
.figs { display: flex; flex-wrap: wrap; gap: 12px; align-items: flex-start; margin: 6px 0; }
figure { margin: 0; max-width: min(100%, 542px); } figure img { display: block; max-width: 100%; height: auto; border: 1px solid var(--line); }
figcaption { font-size: 12px; color: #333; max-width: 540px; margin-top: 2px; }
.iters th { text-align: center; } .iters td { overflow-wrap: break-word; } .iters td:first-child, .iters td:nth-child(2) { white-space: nowrap; }
.scroll { overflow-x: auto; max-width: 100%; } table.log td { overflow-wrap: break-word; max-width: 460px; } table.log td.fields { max-width: none; }
table.log td:first-child, table.log td:nth-child(2) { white-space: nowrap; } tr.gap td { text-align: center; color: var(--muted); font-style: italic; background: #fafafa; }
details.log { margin: 6px 0; } details.log > summary { color: var(--fg); } .kept { font-size: 13px; margin: 2px 0 6px; }
img.colour-bar { border: none; margin-top: 4px; }
figure.missing div { width: 320px; height: 120px; display: flex; align-items: center; justify-content: center; border: 1px dashed #c00; color: #c00; font-size: 12px;
  padding: 8px; text-align: center; }
.k { color: var(--muted); } details summary { cursor: pointer; color: #1a5fb4; font-size: 13px; margin: 4px 0; }
pre { white-space: pre-wrap; font-size: 11px; background: #f5f5f5; padding: 6px; }
footer { margin-top: 30px; color: var(--muted); font-size: 12px; }
"""


def render(run: Run, page: Page, record_warnings: list[str], has_summary: bool) -> str:
    """The whole page. ``record_warnings`` are shown at the top; image problems are sent to ``page.warn``."""
    title = run.procedure_name or run.procedure or "run"
    body = [_header(run, title), _hierarchy(page, run)]
    if run.operator.count:
        body.append(operator_section(run.operator, page.anchors))
    detailed = [s for s in run.subtasks if s.has_details]
    body.append("<h2>Subtasks</h2>")
    if not detailed:
        body.append('<p class="muted">No subtask recorded states, faults, iterations or images.</p>')
    # sections before warnings: building them reports image problems
    sections = [subtask_section(page, s) for s in detailed]
    body += sections
    if run.logs:
        body.append('<section class="subtask">' + event_logs(run.logs, "Recorded events outside any subtask", "the run") + "</section>")
    warnings = list(record_warnings) + page.warnings_seen
    warn_html = ""
    if warnings:
        items = "".join(f"<li>{esc(w)}</li>" for w in warnings)
        warn_html = f'<div class="warnings"><b>Problems with the record ({len(warnings)})</b><ul>{items}</ul></div>'
    sources = "events.jsonl" + (" and summary.json" if has_summary else " (no usable summary.json)")
    footer = f"<footer>Built by spm-automation {esc(__version__)} (<code>spm report</code>) from {esc(sources)}: {run.n_events} events. Self-contained: no external resources.</footer>"
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>Run report: {esc(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n"
        + body[0] + warn_html + "\n" + "\n".join(body[1:]) + "\n" + footer + "\n</main>\n</body>\n</html>\n"
    )


def _header(run: Run, title: str) -> str:
    counts = Counter(s.status for s in run.subtasks)
    tally = ", ".join(f"{n} {st}" for st, n in counts.items())
    reason = f" {esc(run.reason)}" if run.reason else ""
    caps = f' <span class="muted">({esc(", ".join(run.capabilities))})</span>' if run.capabilities else ""
    rows = [
        ("status", f"{fmt.badge(run.status)}{reason}"),
        ("procedure", f"{esc(run.procedure or '—')}" + (f' <span class="muted">{esc(run.workflow)}</span>' if run.workflow else "")),
        ("backend", f"{esc(run.backend or '—')}{caps}"),
        ("seed", esc(fmt.value(run.seed))),
        ("started", f"{esc(run.started_at)} (UTC)" if run.started_at else "—"),
        ("duration", f"{esc(fmt.duration(run.wall_s))} wall clock · {esc(fmt.duration(run.sim_s))} simulated (backend clock)"),
        ("subtasks", f"{len(run.subtasks)}: {esc(tally)}"),
    ]
    facts = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in rows)
    out = [f"<header><h1>Run report: {esc(title)}</h1>", f'<table class="facts">{facts}</table>']
    strip = _run_strip(run)
    if strip:
        out.append(f'<h4>Subtasks over time</h4>{strip}')
    if run.incidents:
        out.append("<h4>Faults and safe stops outside any subtask</h4>" + incident_list(run.incidents))
    out.append("</header>")
    return "\n".join(out)


def _run_strip(run: Run) -> str:
    subs = [s for s in run.subtasks if s.t_start is not None and s.t_end is not None]
    if not subs:
        return ""
    segs = [Segment(s.t_start, s.t_end, s.id, STATUS_COLOURS.get(s.status or "", "#c9a400"), f"{s.id}: {s.status} ({s.t_start:.2f}–{s.t_end:.2f} s)") for s in subs]
    markers = [Marker(e.get("t_sim_s") if isinstance(e.get("t_sim_s"), (int, float)) else None, "#c62828", f"fault in {s.id}: {fmt.value(e.get('reason'))}")
               for s in run.subtasks for e in s.incidents if e["type"] == "fault"]
    markers += [Marker(e.get("t_sim_s") if isinstance(e.get("t_sim_s"), (int, float)) else None, "#c62828", f"fault: {fmt.value(e.get('reason'))}")
                for e in run.incidents if e["type"] == "fault"]
    by_operator = operator_actions.markers(run.operator.kept)
    return strip_svg(segs, markers + by_operator, aria="subtasks over time", reach=[m.t for m in by_operator if m.t is not None])


def _hierarchy(page: Page, run: Run) -> str:
    head = "<tr><th>subtask</th><th>name</th><th>type</th><th>arm</th><th>status</th><th>reason</th><th>iterations</th><th>duration</th></tr>"
    rows = []
    for ph in run.phases:
        st = f' <span class="muted">· {esc(ph.status)}</span>' if ph.status else ""
        rows.append(f'<tr><td class="phase" colspan="8">phase {esc(ph.id)}' + (f' <span class="muted">{esc(ph.name)}</span>' if ph.name else "") + f"{st}</td></tr>")
        rows += [_row(page, s) for s in ph.subtasks]
    if run.extra:
        label = "in the record, not in the plan" if run.phases else "subtasks (the record has no plan: run_start is missing)"
        rows.append(f'<tr><td class="phase" colspan="8">{esc(label)}</td></tr>')
        rows += [_row(page, s) for s in run.extra]
    proc = run.procedure_name or run.procedure or "?"
    return f'<h2>Surgical process model</h2><p>procedure <b>{esc(run.procedure or "?")}</b> <span class="muted">{esc(proc)}</span></p><table class="grid spm">{head}{"".join(rows)}</table>'


def _row(page: Page, s: Subtask) -> str:
    ident = f'<a href="#{page.anchor(s)}">{esc(s.id)}</a>' if s.has_details else esc(s.id)
    cells = [
        f'<td class="indent">{ident}</td>',
        f"<td>{esc(s.name or '')}</td>",
        f"<td>{esc(s.type or '—')}</td>",
        f"<td>{esc(s.arm or '—')}</td>",
        f"<td>{fmt.badge(s.status)}</td>",
        f'<td class="reasoncell small">{esc(s.reason or "")}</td>',
        f"<td>{esc(fmt.value(s.iterations)) if s.iterations else ''}</td>",
        f"<td>{esc(fmt.duration(s.duration_s)) if s.duration_s else ''}</td>",
    ]
    return "<tr>" + "".join(cells) + "</tr>"
