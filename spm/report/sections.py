"""One subtask's section of the page: state timeline, faults and safe stops, iteration table and
trends, and the perception gallery (every event with ``images`` or ``series``, per iteration)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from spm.report import embed, fmt
from spm.report.fmt import esc
from spm.machine import TERMINAL_STATUS
from spm.report.model import META_FIELDS, Subtask, number
from spm.report.plot import line_plot
from spm.report.timeline import Marker, first_cycle, state_colours, state_segments, state_totals, strip_svg

PREFERRED_FIELDS = ("status", "reason", "confidence", "exposure_fraction", "exposed", "target")
HIDDEN_MEDIA_FIELDS = META_FIELDS | {"iteration", "images", "series"}
UNIT = re.compile(r"_(mm|m|s|ms|deg|rad|px|mm_s|deg_s|pct)$")
ZOOM_ABOVE = 12
"""A state strip with more segments than this also gets a zoom on its first cycle."""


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
    out.append("</section>")
    return "\n".join(out)


# ---------------------------------------------------------------------- timeline
def _timeline(sub: Subtask) -> str:
    colours = state_colours([t.state for t in sub.transitions])
    segs = state_segments(sub.transitions, sub.t_end, colours)
    final = sub.transitions[-1].state
    markers = [Marker(number(e.get("t_sim_s")), "#c62828" if e["type"] == "fault" else "#ef6c00", f"{e['type']}: {fmt.value(e.get('reason'))}")
               for e in sub.incidents if e["type"] in ("fault", "safe_stop")]
    # the final (terminal) state is the end label, not a zero-width segment
    body = segs[:-1] if len(segs) > 1 and segs[-1].start == segs[-1].end else segs
    end = (final, colours[final]) if sub.ended or final in TERMINAL_STATUS else ("record ends", "#777777")
    out = ['<h4>States</h4>', strip_svg(body, markers, end_label=end, aria=f"states of {sub.id}")]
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
    rows = "".join(
        f"<tr><td>{esc(fmt.value(t.t))}</td><td>{esc(t.source or '—')}</td><td>{esc(t.trigger or '—')}</td><td>{esc(t.state)}</td></tr>"
        for t in sub.transitions
    )
    out.append(f'<details><summary>all {len(sub.transitions)} state changes</summary><table class="grid small"><tr><th>t (s)</th><th>from</th><th>via</th><th>to</th></tr>{rows}</table></details>')
    return "\n".join(out)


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
    return (f"iteration {key[1]}" if key[0] == "it" else f"{evs[0]['type']} (event {key[1]})") + when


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
    top = ['<th rowspan="2">iteration</th>', '<th rowspan="2">t (s)</th>']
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
        cells = [esc(it), esc(fmt.value(number(ev.get("t_sim_s"))))]
        for name, subs in columns:
            v = ev.get(name)
            if subs is None:
                cells.append(fmt.cell(v) if name in ev else "")
            else:
                cells += [fmt.cell(v.get(k)) if isinstance(v, dict) and k in v else "" for k in subs]
        evs = media.get(it, [])
        perc = "<br>".join(esc(" ".join(x for x in (fmt.value(e["status"]) if "status" in e else "", fmt.value(e["confidence"]) if "confidence" in e else "") if x) or e["type"]) for e in evs)
        if evs and ("it", it) in selected:
            perc = f'<a href="#{a}-it{it}" title="its images and plots">{perc}</a>'
        elif evs:
            perc += ' <span class="muted">(not embedded)</span>'
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in [*cells, perc]) + "</tr>")
    out = [f"<h4>Iterations ({len(by_it)})</h4>", f'<div class="scroll"><table class="grid small iters">{head}{"".join(rows)}</table></div>']
    out.append(_trends(sub))
    return "\n".join(out)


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
    its = [e for e in sub.iteration_events if number(e.get("iteration")) is not None]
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
    x = [number(e["iteration"]) for e in its]
    for unit, names in fields.items():
        plot = line_plot({n: [e.get(n) for e in its] for n in names}, x=x, size=(540, 220))
        if plot is not None:
            figs.append(_plot_figure(plot, f"per iteration{f' ({unit})' if unit else ''}", "x: iteration", legend=True))
    return f'<div class="figs">{"".join(figs)}</div>' if figs else ""


# ---------------------------------------------------------------------- gallery
def _gallery(page: Page, sub: Subtask, groups, selected: set[tuple]) -> str:
    a = page.anchor(sub)
    n_img = sum(1 for k, evs in groups if k[0] == "it" and _has_images(evs))
    shown = sum(1 for k, evs in groups if k[0] == "it" and k in selected and _has_images(evs))
    out = [f"<h4>Perception and images ({len(groups)} group{'s' if len(groups) != 1 else ''})</h4>"]
    if shown < n_img:
        out.append(f'<p class="note">{n_img} iterations have images; to keep this file small, images are embedded for {shown} of them '
                   f"(the first, the last, evenly spaced ones and any whose status is not ok). The iteration table lists all; "
                   f"every image is in the record's folder.</p>")
    for key, evs in groups:
        if key not in selected:
            continue
        gid = f"{a}-it{key[1]}" if key[0] == "it" else f"{a}-ev{esc(key[1])}"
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
    images = e.get("images") if isinstance(e.get("images"), dict) else {}
    for caption, rel in images.items():
        uri, problem = embed.image_uri(page.run_dir, rel)
        if uri is None:
            page.warn(f"event {e.get('seq')}: image '{caption}': {problem}")
            figs.append(f'<figure class="missing"><div>image not available: {esc(problem)}</div><figcaption>{esc(caption)}</figcaption></figure>')
        else:
            figs.append(f'<figure><img src="{uri}" alt="{esc(caption)}"><figcaption>{esc(caption)}</figcaption></figure>')
    series = e.get("series") if isinstance(e.get("series"), dict) else {}
    if series:
        plot = line_plot(series, size=(540, 240))
        title = " · ".join(str(n) for n in series)
        if plot is None:
            figs.append(f'<figure class="missing"><div>no finite value to plot</div><figcaption>{esc(title)}</figcaption></figure>')
        else:
            figs.append(_plot_figure(plot, title if len(series) == 1 else "", "x: sample index"))
    if figs:
        out.append(f'<div class="figs">{"".join(figs)}</div>')
    return "\n".join(out)


def _plot_figure(plot, title: str, x_note: str, legend: bool = False) -> str:
    legend = "".join(f'<span class="chip"><i style="background:{c}"></i>{esc(n)}</span>' for n, c in plot.legend) if (legend or len(plot.legend) > 1 or not title) else ""
    cap = f"{esc(title)}" + (f" {legend}" if legend else "") + f' <span class="muted">({esc(x_note)})</span>'
    return f'<figure class="plot"><img src="{embed.data_uri(plot.png)}" width="{plot.width}" height="{plot.height}" alt="{esc(title or "plot")}"><figcaption>{cap}</figcaption></figure>'
