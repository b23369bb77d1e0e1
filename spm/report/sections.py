"""One subtask's section of the page: state timeline, faults and safe stops, iteration table and
trends, the perception gallery (every event with ``images`` or ``series``, per iteration) and the
events of any other type it recorded (a plugin's own ``ctx.record``), bounded per type.

Iterations are numbered from 1, as the console numbers them: the record's ``iteration`` field
counts from 0 (``ctx.iterations`` before the iteration ends), the page shows ``iteration + 1``."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from spm.report import embed, fmt, operator_actions
from spm.report.fmt import esc
from spm.report.model import LOG_HEAD, LOG_TAIL, META_FIELDS, EventLog, Subtask, number
from spm.report.plot import line_plot
from spm.report.timeline import Marker, bin_segments, first_cycle, state_colours, state_segments, state_totals, strip_svg
from spm.report.views import ColourBar, View, colour_bar_png, parse_view
from spm.run.machine import TERMINAL_STATUS

PREFERRED_FIELDS = ("status", "reason", "confidence", "exposure_fraction", "exposed", "target")
HIDDEN_MEDIA_FIELDS = META_FIELDS | {"iteration", "images", "series", "image_views"}
UNIT = re.compile(r"_(mm|m|s|ms|deg|rad|px|mm_s|deg_s|pct)$")
ZOOM_ABOVE = 12
"""A state strip with more segments than this also gets a zoom on its first cycle."""
STRIP_SLOTS = 600
"""A state strip with more visits than this shows, per slot of time, the state that took most of it."""
CHANGES_HEAD, CHANGES_TAIL = 200, 50
"""The list of state changes: this many from the start and from the end, the rest counted."""
TABLE_LIST_DIGITS = 3
"""Significant digits of the numbers in a list (a position, an axis) in the iteration table, so
that its columns fit the page; the record has them all."""
FIGURE_PX = 540
"""The width an image or plot is shown at, at most (a crop is enlarged up to 2x to it)."""
FIELD_CHARS = 200
"""A field of a recorded event longer than this (as text) is cut, with a note."""
LOG_COLUMNS = 12
"""A recorded event type with more fields than this lists them in one column."""
MOTION_TYPES = ("primitive", "command", "measured", "capture")
"""Types the framework records for every motion and capture: listed last, folded."""


@dataclass
class Page:
    """What every section needs: the record folder, a warning sink, the anchors handed out."""

    run_dir: Path
    on_warning: Callable[[str], None] | None = None
    anchors: dict[str, str] = field(default_factory=dict)
    warnings_seen: list[str] = field(default_factory=list)

    def warn(self, message: str) -> None:
        self.warnings_seen.append(message)
        if self.on_warning is not None:
            self.on_warning(message)

    def anchor(self, sub: Subtask) -> str:
        return self.anchors.setdefault(sub.id, f"sub{len(self.anchors) + 1}")


def subtask_section(page: Page, sub: Subtask) -> str:
    a = page.anchor(sub)
    on = f" on {sub.arm}" if sub.arm else ""
    out = [f'<section class="subtask" id="{a}">',
           f'<h3>{esc(sub.id)} {fmt.badge(sub.status)} <span class="muted">{esc(sub.type or "")}{esc(on)}</span></h3>']
    if sub.name:
        out.append(f'<p class="muted">{esc(sub.name)}</p>')
    facts = [f"iterations {fmt.esc(sub.iterations if sub.iterations is not None else '—')}", f"duration {esc(fmt.duration(sub.duration_s))}"]
    if sub.t_start is not None:
        facts.append(f"t = {sub.t_start:.2f} – {sub.t_end:.2f} s" if sub.t_end is not None else f"from t = {sub.t_start:.2f} s")
    out.append(f'<p>{" · ".join(facts)}</p>')
    if sub.reason:
        out.append(f'<p class="reason st-text-{esc(sub.status if sub.status in fmt.STATUSES else "other")}">{esc(sub.reason)}</p>')
    if sub.transitions:
        out.append(_timeline(sub))
    out.append(_incidents(sub))
    groups = _media_groups(sub)
    selected = _select(groups)
    if sub.iteration_events or any(k[0] == "it" for k, _ in groups):
        out.append(_iterations(page, sub, groups, selected))
    if groups:
        out.append(_gallery(page, sub, groups, selected))
    if sub.logs:
        out.append(event_logs(sub.logs, "Recorded events", "the subtask"))
    out.append("</section>")
    return "\n".join(out)


# ---------------------------------------------------------------------- timeline
def _timeline(sub: Subtask) -> str:
    colours = state_colours([t.state for t in sub.transitions])
    segs = state_segments(sub.transitions, sub.t_end, colours)
    final = sub.transitions[-1].state
    markers = [Marker(number(e.get("t_sim_s")), "#c62828" if e["type"] == "fault" else "#ef6c00", f"{e['type']}: {fmt.value(e.get('reason'))}")
               for e in sub.incidents if e["type"] in ("fault", "safe_stop")]
    markers += operator_actions.markers(sub.operator)
    # the final (terminal) state is the end label, not a zero-width segment
    body = segs[:-1] if len(segs) > 1 and segs[-1].start == segs[-1].end else segs
    end = (final, colours[final]) if sub.ended or final in TERMINAL_STATUS else ("record ends", "#777777")
    out = ['<h4>States</h4>']
    if len(body) > STRIP_SLOTS:
        out.append(f'<p class="note small">{len(body):,} state visits: the strip shows, in each of {STRIP_SLOTS} slots of time, '
                   f"the state that took most of it (every visit is in the totals below).</p>")
        body = bin_segments(body, STRIP_SLOTS)
    out.append(strip_svg(body, markers, end_label=end, aria=f"states of {sub.id}"))
    if len(body) > ZOOM_ABOVE:
        cycle = first_cycle(sub.transitions)
        zsegs = state_segments(cycle[:-1], cycle[-1].t, colours)
        if zsegs and zsegs[0].start is not None and zsegs[-1].end is not None:
            out.append(f'<h4>First cycle: t = {zsegs[0].start:.2f} – {zsegs[-1].end:.2f} s</h4>')
        out.append(strip_svg(zsegs, markers, outside_labels=True, aria=f"first cycle of {sub.id}"))
    chips = []
    for state, colour, n, total in state_totals(segs):
        t = "" if total is None else f" · {fmt.duration(total)}"
        chips.append(f'<span class="chip"><i style="background:{colour}"></i>{esc(state)} ×{n}{esc(t)}</span>')
    out.append(f'<p class="chips">{"".join(chips)}</p>')
    n = len(sub.transitions)
    head, tail = (sub.transitions, []) if n <= CHANGES_HEAD + CHANGES_TAIL else (sub.transitions[:CHANGES_HEAD], sub.transitions[-CHANGES_TAIL:])

    def row(t) -> str:
        return f"<tr><td>{esc(fmt.value(t.t))}</td><td>{esc(t.source or '—')}</td><td>{esc(t.trigger or '—')}</td><td>{esc(t.state)}</td></tr>"

    rows = "".join(row(t) for t in head)
    if tail:
        rows += _gap_row(4, f"{n - len(head) - len(tail):,} state changes left out (changes {len(head) + 1:,} – {n - len(tail):,})")
        rows += "".join(row(t) for t in tail)
    what = f"all {n} state changes" if not tail else f"state changes: the first {len(head)} and the last {len(tail)} of {n:,}"
    out.append(f'<details><summary>{what}</summary><table class="grid small"><tr><th>t (s)</th><th>from</th><th>via</th><th>to</th></tr>{rows}</table></details>')
    return "\n".join(out)


def _gap_row(columns: int, text: str) -> str:
    return f'<tr class="gap"><td colspan="{columns}">… {esc(text)} …</td></tr>'


# ---------------------------------------------------------------------- incidents
def _incidents(sub: Subtask) -> str:
    stops = [e for e in sub.incidents if e["type"] in ("fault", "safe_stop")]
    other = [e for e in sub.incidents if e not in stops]
    out = []
    if stops or sub.transitions:
        out.append("<h4>Faults and safe stops</h4>" + (incident_list(stops) if stops else '<p class="muted">none</p>'))
    if other:
        out.append("<h4>Other events</h4>" + incident_list(other))
    return "\n".join(out)


def incident_list(events: list[dict]) -> str:
    items = []
    for e in events:
        extra = {k: v for k, v in e.items() if k not in META_FIELDS and k not in ("reason", "traceback") and fmt.is_compact(v)}
        t = number(e.get("t_sim_s"))
        head = f'<span class="tag tag-{esc(e["type"])}">{esc(e["type"])}</span> <span class="muted">t = {esc(fmt.value(t))} s</span>'
        detail = " · ".join(f"{esc(k)} {esc(fmt.value(v))}" for k, v in extra.items())
        tb = f'<details><summary>traceback</summary><pre>{esc(e["traceback"])}</pre></details>' if isinstance(e.get("traceback"), str) else ""
        items.append(f'<li>{head} {esc(e.get("reason") or "")}' + (f'<br><span class="muted small">{detail}</span>' if detail else "") + f"{tb}</li>")
    return f'<ul class="incidents">{"".join(items)}</ul>'


# ---------------------------------------------------------------------- media groups
def _media_groups(sub: Subtask) -> list[tuple[tuple, list[dict]]]:
    """Media events by iteration (in order of first appearance); one group per event without one."""
    groups: dict[tuple, list[dict]] = {}
    for e in sub.media:
        it = number(e.get("iteration"))
        key = ("it", int(it)) if it is not None else ("ev", e.get("seq"))
        groups.setdefault(key, []).append(e)
    return list(groups.items())


def _select(groups) -> set[tuple]:
    """The groups whose media are embedded: all, or a subset of the iterations above the limit
    (media outside any iteration are always embedded)."""
    with_images = [k for k, evs in groups if k[0] == "it" and _has_images(evs)]
    if len(with_images) <= embed.MAX_EMBEDDED_GROUPS:
        return {k for k, _ in groups}
    bad = tuple(i for i, k in enumerate(with_images) if any(e.get("status") not in (None, "ok") for e in dict(groups)[k]))
    chosen = {with_images[i] for i in embed.pick_subset(len(with_images), always=bad)}
    return chosen | {k for k, evs in groups if k not in with_images}


def _has_images(evs: list[dict]) -> bool:
    return any(isinstance(e.get("images"), dict) and e["images"] for e in evs)


def _group_title(key: tuple, evs: list[dict]) -> str:
    t = number(evs[0].get("t_sim_s"))
    when = f" · t = {t:.2f} s" if t is not None else ""
    return (f"iteration {shown_iteration(key[1])}" if key[0] == "it" else f"{evs[0]['type']} (event {key[1]})") + when


def shown_iteration(index: int) -> int:
    """The number the console and the page give the iteration whose record field is ``index``."""
    return index + 1


def _iteration_anchor(a: str, index: int) -> str:
    return f"{a}-it{shown_iteration(index)}"


# ---------------------------------------------------------------------- iterations
def _iterations(page: Page, sub: Subtask, groups, selected: set[tuple]) -> str:
    a = page.anchor(sub)
    by_it: dict[int, dict] = {}
    for e in sub.iteration_events:
        it = number(e.get("iteration"))
        if it is not None:
            by_it.setdefault(int(it), {})["iteration"] = e
    media = {k[1]: evs for k, evs in groups if k[0] == "it"}
    for it in media:
        by_it.setdefault(it, {})
    columns = _columns(sub.iteration_events)
    top = ['<th rowspan="2">iter&shy;ation</th>', '<th rowspan="2">t (s)</th>']
    second = []
    for name, subs in columns:
        if subs is None:
            top.append(f'<th rowspan="2">{_header(name)}</th>')
        else:
            top.append(f'<th colspan="{len(subs)}">{_header(name)}</th>')
            second += [f"<th>{_header(k)}</th>" for k in subs]
    top += ['<th rowspan="2">perception</th>']
    head = f'<tr>{"".join(top)}</tr><tr>{"".join(second)}</tr>' if second else f'<tr>{"".join(top)}</tr>'.replace(' rowspan="2"', "")
    rows = []
    for it in sorted(by_it):
        ev = by_it[it].get("iteration", {})
        cells = [esc(shown_iteration(it)), esc(fmt.value(number(ev.get("t_sim_s"))))]
        for name, subs in columns:
            v = ev.get(name)
            if subs is None:
                cells.append(fmt.cell(v, TABLE_LIST_DIGITS) if name in ev else "")
            else:
                cells += [fmt.cell(v.get(k), TABLE_LIST_DIGITS) if isinstance(v, dict) and k in v else "" for k in subs]
        evs = media.get(it, [])
        perc = "<br>".join(esc(" ".join(x for x in (fmt.value(e["status"]) if "status" in e else "", fmt.value(e["confidence"]) if "confidence" in e else "") if x) or e["type"]) for e in evs)
        if evs and ("it", it) in selected and _has_images(evs):
            perc = f'<a href="#{_iteration_anchor(a, it)}" title="its images and plots">{perc}</a>'
        elif evs and ("it", it) in selected:
            perc = f'<a href="#{_iteration_anchor(a, it)}" title="its plots">{perc}</a>'
        elif evs:
            perc += ' <span class="muted">(not embedded)</span>'
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in [*cells, perc]) + "</tr>")
    note = '<span class="muted small">numbered from 1, as on the console</span>'
    out = [f"<h4>Iterations ({len(by_it)}) {note}</h4>", _images_kept(sub, groups, selected, len(by_it)),
           f'<div class="scroll"><table class="grid small iters">{head}{"".join(rows)}</table></div>']
    out.append(_trends(sub))
    return "\n".join(x for x in out if x)


def _images_kept(sub: Subtask, groups, selected: set[tuple], n_iterations: int) -> str:
    """How many iterations kept images on this page (and in the record, if that is more)."""
    with_images = [k for k, evs in groups if k[0] == "it" and _has_images(evs)]
    if not with_images:
        return ""
    shown = sum(1 for k in with_images if k in selected)
    n = max(n_iterations, len(with_images))
    text = f"images kept for {shown} of {n} iteration{'s' if n != 1 else ''}"
    if shown < len(with_images):
        text += (f" on this page (the first, the last, evenly spaced ones and any whose status is not ok, to keep the file small); "
                 f"the record's images/ folder has them for {len(with_images)}")
    return f'<p class="kept">{esc(text)}</p>'


def _columns(events: list[dict]) -> list[tuple[str, list[str] | None]]:
    """The table's columns: every field of the iteration events, in first-seen order; a field whose
    values are all small mappings gets a sub-column per key."""
    names: list[str] = []
    for e in events:
        names += [k for k in e if k not in META_FIELDS and k != "iteration" and k not in names]
    out = []
    for name in names:
        values = [e[name] for e in events if name in e and e[name] is not None]
        subs: list[str] | None = None
        if values and all(isinstance(v, dict) for v in values):
            keys: list[str] = []
            for v in values:
                keys += [str(k) for k in v if str(k) not in keys]
            if len(keys) <= 10 and all(fmt.is_compact(x, 40) for v in values for x in v.values()):
                subs = keys
        out.append((name, subs))
    return out


def _header(name: str) -> str:
    """A column name that may wrap after its underscores."""
    return "_<wbr>".join(esc(part) for part in str(name).split("_"))


def _trends(sub: Subtask) -> str:
    """The numeric fields of the iteration events against the iteration, one plot per unit."""
    numbered = [(e, n) for e in sub.iteration_events if (n := number(e.get("iteration"))) is not None]
    its = [e for e, _ in numbered]
    if len(its) < 2:
        return ""
    fields: dict[str, list[str]] = {}
    for e in its:
        for k, v in e.items():
            if k not in META_FIELDS and k != "iteration" and number(v) is not None:
                m = UNIT.search(k)
                names = fields.setdefault(m.group(1) if m else "", [])
                if k not in names:
                    names.append(k)
    figs = []
    x = [shown_iteration(int(n)) for _, n in numbered]
    for unit, names in fields.items():
        plot = line_plot({n: [e.get(n) for e in its] for n in names}, x=x, size=(FIGURE_PX, 220))
        if plot is not None:
            figs.append(_plot_figure(plot, f"per iteration{f' ({unit})' if unit else ''}", "x: iteration", legend=True))
    return f'<div class="figs">{"".join(figs)}</div>' if figs else ""


# ---------------------------------------------------------------------- gallery
def _gallery(page: Page, sub: Subtask, groups, selected: set[tuple]) -> str:
    a = page.anchor(sub)
    out = [f"<h4>Perception and images ({len(groups)} group{'s' if len(groups) != 1 else ''})</h4>"]
    for key, evs in groups:
        if key not in selected:
            continue
        gid = _iteration_anchor(a, key[1]) if key[0] == "it" else f"{a}-ev{esc(key[1])}"
        out.append(f'<div class="group" id="{gid}"><h5>{esc(_group_title(key, evs))}</h5>')
        for e in evs:
            out.append(_media_event(page, e))
        out.append("</div>")
    return "\n".join(out)


def _media_event(page: Page, e: dict) -> str:
    keys = [k for k in PREFERRED_FIELDS if k in e] + [k for k in e if k not in PREFERRED_FIELDS and k not in HIDDEN_MEDIA_FIELDS]
    facts = []
    for k in keys:
        v = e[k]
        if k == "status":
            facts.append(f'<span class="k">status</span> <span class="tag tag-{"ok" if v == "ok" else "bad"}">{esc(fmt.value(v))}</span>')
        elif v is not None and fmt.is_compact(v):
            facts.append(f'<span class="k">{esc(k)}</span> {esc(fmt.value(v))}')
    out = [f'<p class="facts small"><span class="tag">{esc(e["type"])}</span> ' + " · ".join(facts) + "</p>"]
    figs = []
    images = e.get("images")
    images = images if isinstance(images, dict) else {}
    views = e.get("image_views")
    views = views if isinstance(views, dict) else {}
    for caption, rel in images.items():
        view = View()
        if caption in views:
            view, problems = parse_view(views[caption])
            for issue in problems:
                page.warn(f"event {e.get('seq')}: image '{caption}': image_views: {issue}; shown whole and plain")
        image, problem = embed.embed_image(page.run_dir, rel, view.region_px)
        if image is None:
            page.warn(f"event {e.get('seq')}: image '{caption}': {problem}")
            figs.append(f'<figure class="missing"><div>image not available: {esc(problem)}</div><figcaption>{esc(caption)}</figcaption></figure>')
        else:
            figs.append(_image_figure(image, str(caption), view.colour_bar))
    series = e.get("series") if isinstance(e.get("series"), dict) else {}
    if series:
        plot = line_plot(series, size=(FIGURE_PX, 240))
        title = " · ".join(str(n) for n in series)
        if plot is None:
            figs.append(f'<figure class="missing"><div>no finite value to plot</div><figcaption>{esc(title)}</figcaption></figure>')
        else:
            figs.append(_plot_figure(plot, title if len(series) == 1 else "", "x: sample index"))
    if figs:
        out.append(f'<div class="figs">{"".join(figs)}</div>')
    return "\n".join(out)


def _image_figure(image: embed.Embedded, caption: str, bar: ColourBar | None) -> str:
    """An image (a crop enlarged up to 2x), its colour bar if it has one, and its caption."""
    width = image.width
    shown = None if width is None else min(FIGURE_PX, 2 * width if image.crop else width)
    size = f' width="{shown}"' if shown else ""
    parts = [f'<figure><img src="{image.uri}"{size} alt="{esc(caption)}">']
    notes = [esc(caption)]
    if image.crop is not None and image.size is not None:
        u0, v0, u1, v1 = image.crop
        notes.append(f'<span class="muted">(cropped: u {u0}–{u1 - 1}, v {v0}–{v1 - 1} px of {image.size[0]} × {image.size[1]})</span>')
    if bar is not None:
        png, w, h = colour_bar_png(bar, shown or FIGURE_PX)
        label = f"{bar.quantity} {fmt.value(bar.lo)} – {fmt.value(bar.hi)} {bar.unit}".rstrip() + ", left to right"
        parts.append(f'<img class="colour-bar" src="{embed.data_uri(png)}" width="{w}" height="{h}" alt="colour bar: {esc(label)}">')
        notes.append(f'<br><span class="k">colour</span> {esc(label)}' + (f"; {esc(bar.invalid)}" if bar.invalid else ""))
    parts.append(f'<figcaption>{" ".join(notes)}</figcaption></figure>')
    return "".join(parts)


def _plot_figure(plot, title: str, x_note: str, legend: bool = False) -> str:
    chips = "".join(f'<span class="chip"><i style="background:{c}"></i>{esc(n)}</span>' for n, c in plot.legend) if (legend or len(plot.legend) > 1 or not title) else ""
    cap = f"{esc(title)}" + (f" {chips}" if chips else "") + f' <span class="muted">({esc(x_note)})</span>'
    return f'<figure class="plot"><img src="{embed.data_uri(plot.png)}" width="{plot.width}" height="{plot.height}" alt="{esc(title or "plot")}"><figcaption>{cap}</figcaption></figure>'


# ---------------------------------------------------------------------- recorded events
def event_logs(logs: dict[str, EventLog], title: str, who: str) -> str:
    """Events of types the report has no other place for, one table per type: the first
    :data:`LOG_HEAD` and the last :data:`LOG_TAIL` with the count of those left out. Plugin types
    first and unfolded; the framework's motion records last and folded."""
    order = [k for k in logs if k not in MOTION_TYPES] + [k for k in MOTION_TYPES if k in logs]
    total = sum(log.count for log in logs.values())
    intro = (f"{total:,} event{'s' if total != 1 else ''} of {len(logs)} type{'s' if len(logs) != 1 else ''} that {esc(who)} recorded "
             f"and the sections above do not show (a plugin's own <code>ctx.record</code>; the framework's record of motions and "
             f"captures, folded); of each type the first {LOG_HEAD} and the last {LOG_TAIL}, with the count.")
    out = [f"<h4>{esc(title)}</h4>", f'<p class="muted small">{intro}</p>']
    out += [_log_table(logs[k], folded=k in MOTION_TYPES) for k in order]
    return "\n".join(out)


def _log_table(log: EventLog, folded: bool) -> str:
    kept = [*log.head, *log.tail]
    names: list[str] = []
    for e in kept:
        names += [k for k in e if k not in META_FIELDS and k not in names]
    wide = len(names) > LOG_COLUMNS
    head = "<tr><th>#</th><th>t (s)</th>" + ("<th>fields</th>" if wide else "".join(f"<th>{_header(n)}</th>" for n in names)) + "</tr>"
    n_cols = 2 + (1 if wide else len(names))

    def row(number_in_type: int, e: dict) -> str:
        cells = [f"<td>{number_in_type:,}</td>", f'<td>{esc(fmt.value(number(e.get("t_sim_s"))))}</td>']
        if wide:
            cells.append('<td class="fields">' + " · ".join(f'<span class="k">{esc(k)}</span> {_field(k, e[k])}' for k in names if k in e) + "</td>")
        else:
            cells += [f"<td>{_field(k, e[k])}</td>" if k in e else "<td></td>" for k in names]
        return "<tr>" + "".join(cells) + "</tr>"

    rows = [row(i + 1, e) for i, e in enumerate(log.head)]
    first_tail = log.count - len(log.tail) + 1
    if log.left_out:
        rows.append(_gap_row(n_cols, f"{log.left_out:,} {log.type} events left out (#{len(log.head) + 1:,} – #{first_tail - 1:,})"))
    rows += [row(first_tail + i, e) for i, e in enumerate(log.tail)]
    span = ""
    if log.t_first is not None and log.t_last is not None:
        span = f" · t = {log.t_first:.2f} s" if log.t_first == log.t_last else f" · t = {log.t_first:.2f} – {log.t_last:.2f} s"
    left = f" · {log.left_out:,} left out" if log.left_out else ""
    if folded:
        left += " · the framework's record of every motion and capture"
    summary = f'<span class="tag">{esc(log.type)}</span> <span class="muted">{log.count:,} event{"s" if log.count != 1 else ""}{esc(span)}{esc(left)}</span>'
    table = f'<div class="scroll"><table class="grid small log">{head}{"".join(rows)}</table></div>'
    return f'<details class="log"{"" if folded else " open"}><summary>{summary}</summary>{table}</details>'


def _field(name: str, v: object) -> str:
    """A recorded field's value as HTML: escaped, ``iteration`` numbered as the console numbers
    it, cut after :data:`FIELD_CHARS` characters with a note of the full length."""
    if name == "iteration" and isinstance(v, int) and not isinstance(v, bool):
        v = shown_iteration(v)
    text = fmt.value(v)
    if len(text) <= FIELD_CHARS:
        return esc(text)
    return f'{esc(text[:FIELD_CHARS])}… <span class="muted">(cut: {len(text):,} characters)</span>'
