"""Timelines as inline SVG: a horizontal strip of segments (states of a subtask, or subtasks of a
run) over simulated time, with labels where they fit, a tooltip on every segment, markers for
faults and a time axis. Without usable times the segments get equal widths."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

from spm.report.model import Transition
from spm.report.plot import nice_ticks, tick_label

STATE_COLOURS = {"done": "#2e7d32", "safe_stop": "#c62828", "fault": "#7f0000", "aborted": "#e65100", "refused": "#6a1b9a"}
STATUS_COLOURS = {"succeeded": "#2e7d32", "failed": "#c62828", "aborted": "#e65100", "refused": "#6a1b9a", "skipped": "#9e9e9e"}
PALETTE = ["#4e79a7", "#f2a541", "#76b7b2", "#8cd17d", "#edc948", "#b07aa1", "#ff9da7", "#9c755f", "#d37295", "#a0cbe8", "#bab0ac", "#499894"]
CHAR_W = 6.2  # px per character at font-size 11 (sans-serif), a safe estimate


@dataclass
class Segment:
    start: float | None
    end: float | None
    label: str
    colour: str
    title: str


@dataclass
class Marker:
    t: float | None
    colour: str
    title: str


def state_colours(states: list[str]) -> dict[str, str]:
    """A colour per state: fixed ones for the safety tail, the palette in order of first appearance."""
    out: dict[str, str] = {}
    i = 0
    for s in states:
        if s in out:
            continue
        if s in STATE_COLOURS:
            out[s] = STATE_COLOURS[s]
        else:
            out[s] = PALETTE[i % len(PALETTE)]
            i += 1
    return out


def state_segments(transitions: list[Transition], t_end: float | None, colours: dict[str, str]) -> list[Segment]:
    """One segment per state visit: from entering it to the next transition (the last: to t_end)."""
    segs = []
    for i, tr in enumerate(transitions):
        nxt = transitions[i + 1] if i + 1 < len(transitions) else None
        end = nxt.t if nxt is not None else (t_end if t_end is not None else tr.t)
        how = f" (from {tr.source} via {tr.trigger})" if tr.source else " (initial)"
        leave = f", left via {nxt.trigger}" if nxt is not None and nxt.trigger else ""
        span = f"{tr.t:.3f}–{end:.3f} s, {end - tr.t:.3f} s" if tr.t is not None and end is not None else "time not recorded"
        segs.append(Segment(tr.t, end, tr.state, colours.get(tr.state, "#999999"), f"{tr.state}: {span}{how}{leave}"))
    return segs


def first_cycle(transitions: list[Transition]) -> list[Transition]:
    """The transitions up to (not including) the first re-entry of a state: one loop of a looping machine."""
    seen: set[str] = set()
    for i, tr in enumerate(transitions):
        if tr.state in seen:
            return transitions[: i + 1]  # keep the re-entry, so the cycle's last state has an end
        seen.add(tr.state)
    return transitions


def _text_colour(hex_colour: str) -> str:
    h = hex_colour.lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) for i in (0, 2, 4))
    return "#000" if 0.299 * r + 0.587 * g + 0.114 * b > 150 else "#fff"


BAR_Y, BAR_H = 16, 26
"""The strip's bar: top and height (px of the picture)."""
ROW_H = 14
"""Height of a row of labels below the bar (px)."""


def strip_svg(
    segments: list[Segment],
    markers: Sequence[Marker] = (),
    end_label: tuple[str, str] | None = None,
    outside_labels: bool = False,
    width: int = 1000,
    aria: str = "timeline",
    reach: Sequence[float] = (),
) -> str:
    """The strip as an ``<svg>`` element (scales to its container's width); its time axis spans the
    segments and the times in ``reach`` (s: markers that must show even outside every segment)."""
    scale = _Scale.of(segments, reach, width, end_label is not None)
    rows_below = 3 if outside_labels else 0
    axis_y = BAR_Y + BAR_H + 6 + rows_below * ROW_H
    height = axis_y + 26
    parts = [f'<svg class="strip" viewBox="0 0 {width} {height}" width="100%" role="img" aria-label="{escape(aria)}" font-family="sans-serif" font-size="11">']
    parts.append(f'<rect x="{scale.left}" y="{BAR_Y}" width="{scale.span}" height="{BAR_H}" fill="#f3f3f3"/>')
    parts += _segment_parts(segments, scale, rows_below, width)
    parts += _marker_parts(markers, scale)
    if end_label:
        text, colour = end_label
        parts.append(f'<text x="{scale.left + scale.span + 8}" y="{BAR_Y + BAR_H / 2 + 4}" fill="{colour}" font-weight="bold">→ {escape(text)}</text>')
    parts += _axis_parts(scale, axis_y)
    parts.append("</svg>")
    return "".join(parts)


@dataclass(frozen=True)
class _Scale:
    """Simulated time (s) to x (px) along the strip; untimed, slot ``i`` of equal width spans [i, i + 1]."""

    t0: float
    t1: float
    timed: bool
    left: int
    span: int

    @classmethod
    def of(cls, segments: list[Segment], reach: Sequence[float], width: int, end_label: bool) -> _Scale:
        times = [t for s in segments for t in (s.start, s.end) if t is not None] + list(reach)
        timed = bool(times) and max(times) > min(times) and all(s.start is not None and s.end is not None for s in segments)
        t0, t1 = (min(times), max(times)) if timed else (0.0, float(len(segments) or 1))
        left, right = 16, 90 if end_label else 22  # room for the first and last tick labels
        return cls(t0, t1, timed, left, width - left - right)

    def x(self, t: float) -> float:
        return self.left + (t - self.t0) / (self.t1 - self.t0) * self.span


def _segment_parts(segments: list[Segment], scale: _Scale, rows_below: int, width: int) -> list[str]:
    """A rect per segment with its tooltip; its label inside where it fits, else (with
    ``rows_below``) on the first row below the bar where it does not overlap another."""
    parts = []
    row_end = [-1e9] * rows_below
    for i, s in enumerate(segments):
        a, b = (scale.x(s.start), scale.x(s.end)) if scale.timed and s.start is not None and s.end is not None else (scale.x(i), scale.x(i + 1))
        w = max(b - a, 0.6)
        parts.append(f'<rect x="{a:.2f}" y="{BAR_Y}" width="{w:.2f}" height="{BAR_H}" fill="{s.colour}"><title>{escape(s.title)}</title></rect>')
        need = len(s.label) * CHAR_W + 6
        if w >= need:
            parts.append(f'<text x="{a + w / 2:.2f}" y="{BAR_Y + BAR_H / 2 + 4}" text-anchor="middle" fill="{_text_colour(s.colour)}" pointer-events="none">{escape(s.label)}</text>')
            continue
        cx = a + w / 2
        lx = min(max(cx, need / 2), width - need / 2)  # the label stays inside the picture
        r = next((r for r in range(rows_below) if lx - need / 2 > row_end[r]), None)
        if r is not None:
            row_end[r] = lx + need / 2
            ly = BAR_Y + BAR_H + 12 + r * ROW_H
            parts.append(f'<path d="M{cx:.2f},{BAR_Y + BAR_H} L{cx:.2f},{BAR_Y + BAR_H + 3} L{lx:.2f},{ly - 9}" fill="none" stroke="#888" stroke-width="0.7"/>')
            parts.append(f'<text x="{lx:.2f}" y="{ly}" text-anchor="middle" fill="#333">{escape(s.label)}</text>')
    return parts


def _marker_parts(markers: Sequence[Marker], scale: _Scale) -> list[str]:
    """A line and a triangle per marker inside the strip's time span, with its tooltip."""
    parts = []
    for m in markers:
        if m.t is None or not scale.timed or not scale.t0 - 1e-9 <= m.t <= scale.t1 + 1e-9:
            continue  # outside this strip: the list below the strip has it
        x = scale.x(m.t)
        parts.append(f'<g><title>{escape(m.title)}</title><line x1="{x:.2f}" y1="{BAR_Y - 4}" x2="{x:.2f}" y2="{BAR_Y + BAR_H + 2}" stroke="{m.colour}" stroke-width="2"/>'
                     f'<path d="M{x - 5:.2f},{BAR_Y - 12} L{x + 5:.2f},{BAR_Y - 12} L{x:.2f},{BAR_Y - 3} Z" fill="{m.colour}"/></g>')
    return parts


def _axis_parts(scale: _Scale, axis_y: int) -> list[str]:
    """The time axis with round ticks (s), or a note when no time is known."""
    left, span = scale.left, scale.span
    parts = [f'<line x1="{left}" y1="{axis_y}" x2="{left + span}" y2="{axis_y}" stroke="#666"/>']
    if not scale.timed:
        parts.append(f'<text x="{left}" y="{axis_y + 16}" fill="#444">no simulated time elapsed or recorded: one equal slot per step</text>')
        return parts
    for t in nice_ticks(scale.t0, scale.t1, 9):
        x = scale.x(t)
        parts.append(f'<line x1="{x:.2f}" y1="{axis_y}" x2="{x:.2f}" y2="{axis_y + 4}" stroke="#666"/>')
        parts.append(f'<text x="{x:.2f}" y="{axis_y + 16}" text-anchor="middle" fill="#444">{escape(tick_label(t))} s</text>')
    return parts


def state_totals(segments: list[Segment]) -> list[tuple[str, str, int, float | None]]:
    """(state, colour, visits, total time) in order of first visit."""
    out: dict[str, list] = {}
    for s in segments:
        row = out.setdefault(s.label, [s.colour, 0, 0.0])
        row[1] += 1
        if s.start is not None and s.end is not None and row[2] is not None:
            row[2] += s.end - s.start
        else:
            row[2] = None
    return [(k, c, n, t) for k, (c, n, t) in out.items()]


def bin_segments(segments: list[Segment], slots: int) -> list[Segment]:
    """At most ``slots`` segments for a strip of many: the time (or, untimed, the visits) cut into
    ``slots`` equal slots, each shown as the state that took most of it, neighbours with the same
    state merged. The tooltip says how many visits a stretch stands for."""
    if len(segments) <= slots:
        return segments
    starts = [s.start for s in segments if s.start is not None]
    ends = [s.end for s in segments if s.end is not None]
    timed = len(starts) == len(ends) == len(segments)
    t0 = min(starts) if timed else 0.0
    t1 = max(ends) if timed else float(len(segments))
    if not timed or t1 <= t0:
        timed, t0, t1 = False, 0.0, float(len(segments))
    width = (t1 - t0) / slots
    time_in: list[dict[str, float]] = [{} for _ in range(slots)]
    visits = [0] * slots
    colours: dict[str, str] = {}
    for i, s in enumerate(segments):
        a, b = (starts[i], ends[i]) if timed else (float(i), float(i + 1))
        first = min(int((a - t0) / width), slots - 1)
        last = min(int((b - t0) / width), slots - 1)
        visits[first] += 1
        colours.setdefault(s.label, s.colour)
        for k in range(first, last + 1):
            lo, hi = max(a, t0 + k * width), min(b, t0 + (k + 1) * width)
            share = max(hi - lo, 1e-12 * width)  # a zero-length visit still counts a little
            time_in[k][s.label] = time_in[k].get(s.label, 0.0) + share
    out: list[Segment] = []
    run_label, run_start, run_visits = None, 0, 0

    def close(end_slot: int) -> None:
        if run_label is None:
            return
        a, b = t0 + run_start * width, t0 + end_slot * width
        where = f"t = {a:.3f}–{b:.3f} s" if timed else f"visits {int(a) + 1}–{int(b)}"
        out.append(Segment(a if timed else None, b if timed else None, run_label, colours[run_label],
                           f"{run_label} most of the time, {where}: {run_visits} state visit{'s' if run_visits != 1 else ''} begin here"))

    for k in range(slots):
        if not time_in[k]:
            label = run_label  # a slot inside one long visit that began earlier
        else:
            label = max(time_in[k].items(), key=lambda kv: kv[1])[0]
        if label != run_label or not timed:  # untimed slots are equal-width: one segment each
            close(k)
            run_label, run_start, run_visits = label, k, 0
        run_visits += visits[k]
    close(slots)
    return out
