"""``DIR/sweep.html``: one self-contained page (figures embedded as PNG, no script) from the
results table and ``sweep.json`` alone, so ``spm sweep --report DIR`` rebuilds it at any time.

It shows the outcome (success with a 95 % Wilson interval, statuses), the success rate per value
(or per range) of each factor with its interval, the iterations and error distributions, the error
against each numeric factor, and the worst samples linked to their own ``report.html``. Figures
are drawn with matplotlib (Agg); the CSS, badges and value formatting are the run report's
(:mod:`spm.report.html`, :mod:`spm.report.fmt`).
"""

from __future__ import annotations

import io
import json
import math
import os
from collections import Counter
from pathlib import Path
from typing import Any

from spm.report import fmt
from spm.report.embed import data_uri
from spm.report.fmt import esc

PAGE = "sweep.html"
Z95 = 1.959963984540054
BINS = 5
"""Numeric factors are cut into this many equal ranges for the success rate."""
STATUS_COLOURS = {"succeeded": "#2e7d32", "failed": "#c62828", "aborted": "#e65100", "refused": "#6a1b9a", "invalid": "#555555", "error": "#000000", "crashed": "#000000"}


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (Wilson 1927; recommended over the
    normal approximation for small n and rates near 0 or 1 by Brown, Cai and DasGupta, Statist.
    Sci. 16(2):101-133, 2001, eq. 4). (nan, nan) for n = 0."""
    if n <= 0:
        return math.nan, math.nan
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


# ----------------------------------------------------------------------------- data


def _errors_of(row: dict, column: str | None) -> list[float]:
    if column is None:
        return []
    v = row.get(column)
    values = v if isinstance(v, list) else [v]
    return [float(x) for x in values if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)]


def worst_error(row: dict, column: str | None) -> float | None:
    errs = _errors_of(row, column)
    return max(errs) if errs else None


def groups_of(rows: list[dict], name: str, numeric: bool) -> list[tuple[str, list[dict]]]:
    """Rows grouped by a factor's value (in order of first appearance), or by equal ranges of a
    numeric factor."""
    values = [r.get(name) for r in rows]
    if numeric:
        nums = [float(v) for v in values if isinstance(v, (int, float))]
        if not nums:
            return []
        lo, hi = min(nums), max(nums)
        if hi == lo:
            return [(fmt.value(lo), rows)]
        edges = [lo + (hi - lo) * i / BINS for i in range(BINS + 1)]
        out = []
        for i in range(BINS):
            a, b = edges[i], edges[i + 1]
            sel = [r for r in rows if isinstance(r.get(name), (int, float)) and (a <= r[name] < b or (i == BINS - 1 and r[name] == b))]
            out.append((f"{a:.4g}–{b:.4g}", sel))
        return out
    keys: dict[str, list[dict]] = {}
    for r in rows:
        keys.setdefault(fmt.value(r.get(name)), []).append(r)
    return list(keys.items())


# ----------------------------------------------------------------------------- figures


def _figure(width_in: float = 6.4, height_in: float = 3.0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(width_in, height_in), dpi=100)
    return plt, fig, ax


def _png(plt, fig) -> str:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return data_uri(buf.getvalue())


def rate_figure(name: str, groups: list[tuple[str, list[dict]]]) -> str | None:
    """Success rate per group with its 95 % Wilson interval (bars and error bars)."""
    shown = [(label, rows) for label, rows in groups if rows]
    if not shown:
        return None
    plt, fig, ax = _figure(max(4.0, 1.0 + 0.9 * len(shown)), 2.8)
    xs = list(range(len(shown)))
    rates, lo, hi = [], [], []
    for _, rows in shown:
        k = sum(bool(r.get("success")) for r in rows)
        a, b = wilson_interval(k, len(rows))
        p = k / len(rows)
        rates.append(p)
        lo.append(max(0.0, p - a))  # rounding can put an end a hair past p
        hi.append(max(0.0, b - p))
    ax.bar(xs, rates, color="#8fd19e", edgecolor="#1b5e20")
    ax.errorbar(xs, rates, yerr=[lo, hi], fmt="none", ecolor="#333", capsize=4)
    for x, (_, rows) in zip(xs, shown):
        ax.text(x, 0.02, f"n={len(rows)}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(xs, [label for label, _ in shown], rotation=20 if len(shown) > 4 else 0, ha="right" if len(shown) > 4 else "center", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_xlabel(name)
    ax.grid(axis="y", alpha=0.3)
    return _png(plt, fig)


def histogram_figure(series: dict[str, list[float]], xlabel: str, goal: float | None = None, integer: bool = False) -> str | None:
    """Histograms of ``series`` (name -> values) on shared bins; ``goal``: a vertical line."""
    values = [v for vs in series.values() for v in vs]
    if not values:
        return None
    plt, fig, ax = _figure(6.4, 2.8)
    lo, hi = min(values), max(values)
    if integer:
        bins = [b - 0.5 for b in range(int(lo), int(hi) + 2)] if hi - lo <= 30 else 20
    else:
        bins = 30 if hi > lo else 1
    colours = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e"]
    for (name, vs), colour in zip(series.items(), colours):
        if vs:
            ax.hist(vs, bins=bins, alpha=0.6, color=colour, label=f"{name} (n={len(vs)})", edgecolor="white", linewidth=0.4)
    if goal is not None:
        ax.axvline(goal, color="#c62828", linestyle="--", linewidth=1.2, label=f"goal {goal:g}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _png(plt, fig)


def scatter_figure(rows: list[dict], factor: str, column: str, goal: float | None) -> str | None:
    """Each sample's worst ``column`` against ``factor``, coloured by status."""
    points = [(r.get(factor), worst_error(r, column), r.get("status")) for r in rows]
    points = [(x, y, s) for x, y, s in points if isinstance(x, (int, float)) and y is not None]
    if not points:
        return None
    plt, fig, ax = _figure(4.6, 3.0)
    for status in dict.fromkeys(s for _, _, s in points):
        sel = [(x, y) for x, y, s in points if s == status]
        ax.scatter([x for x, _ in sel], [y for _, y in sel], s=16, color=STATUS_COLOURS.get(str(status), "#c9a400"), label=f"{status} ({len(sel)})", alpha=0.8)
    if goal is not None:
        ax.axhline(goal, color="#c62828", linestyle="--", linewidth=1.0)
    ax.set_xlabel(factor)
    ax.set_ylabel(f"worst {column}")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _png(plt, fig)


# ----------------------------------------------------------------------------- page


def _img(uri: str | None, alt: str) -> str:
    return f'<figure><img src="{uri}" alt="{esc(alt)}"><figcaption>{esc(alt)}</figcaption></figure>' if uri else f'<p class="muted">{esc(alt)}: nothing to draw</p>'


def _pct(k: int, n: int) -> str:
    if n == 0:
        return "—"
    a, b = wilson_interval(k, n)
    return f"{k}/{n} ({k / n:.1%}; 95 % CI {a:.1%}–{b:.1%})"


def _rate_table(groups: list[tuple[str, list[dict]]]) -> str:
    rows = "".join(f"<tr><td>{esc(label)}</td><td>{len(sel)}</td><td>{esc(_pct(sum(bool(r.get('success')) for r in sel), len(sel)))}</td></tr>" for label, sel in groups)
    return f'<table class="grid small"><tr><th>value</th><th>samples</th><th>succeeded</th></tr>{rows}</table>'


def _link(row: dict) -> str:
    rel = row.get("report")
    ident = esc(row["sample_id"])
    return f'<a href="{esc(rel)}">{ident}</a>' if rel else ident


def build_page(sweep_dir: Path) -> Path:
    """Write ``sweep_dir/sweep.html`` from ``sweep.json`` and the results table; return its path."""
    from spm.sweep.table import ResultTable

    sweep_dir = Path(sweep_dir)
    meta = json.loads((sweep_dir / "sweep.json").read_text(encoding="utf-8"))
    rows = ResultTable(sweep_dir).rows()
    html = render_page(meta, rows)
    out = sweep_dir / PAGE
    tmp = out.with_name(PAGE + ".tmp")
    tmp.write_text(html, encoding="utf-8")
    os.replace(tmp, out)
    return out


def render_page(meta: dict, rows: list[dict]) -> str:
    from spm import __version__
    from spm.report.html import CSS

    report = meta.get("report") or {}
    factors: dict[str, Any] = meta.get("factors") or {}
    error = report.get("error")
    goal = report.get("error_goal")
    n = len(rows)
    ok = sum(bool(r.get("success")) for r in rows)
    statuses = Counter(r.get("status") for r in rows)
    walls = [r["wall_s"] for r in rows if isinstance(r.get("wall_s"), (int, float))]
    body = [f"<header><h1>Sweep: {esc(Path(meta.get('spec', '?')).name)}</h1>"]
    facts = [
        ("SPEC", esc(meta.get("spec"))),
        ("workflow", esc(meta.get("workflow")))
        if meta.get("mode") != "replay"
        else ("replayed", "the kept stereo pairs of recorded runs, with each sample's perception params; succeeded: no decision changed"),
        ("backend", esc(meta.get("backend") or "the workflow's")),
        ("samples", f"{n} in the table of {meta.get('samples_in_spec')} in the SPEC (seed {esc(meta.get('seed'))})"),
        ("succeeded", esc(_pct(ok, n))),
        ("statuses", " ".join(f"{fmt.badge(s)} {c}" for s, c in statuses.most_common())),
        ("time per sample", f"mean {esc(fmt.duration(sum(walls) / len(walls)))}, max {esc(fmt.duration(max(walls)))} (wall, in the worker)" if walls else "—"),
        ("table", '<a href="results.csv">results.csv</a> · <a href="results.parquet">results.parquet</a>'),
    ]
    body.append('<table class="facts">' + "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in facts) + "</table></header>")

    body.append("<h2>Success rate per factor</h2><p class=\"muted\">Bars: the share of samples that succeeded; whiskers: the 95 % Wilson interval.</p>")
    for name in report.get("factors") or list(factors):
        info = factors.get(name, {})
        groups = groups_of(rows, name, bool(info.get("numeric")))
        figure = _img(rate_figure(name, groups), f"success rate by {name}")
        body.append(f'<div class="group"><h3>{esc(name)} <span class="muted small">{esc(info.get("kind", ""))}</span></h3><div class="figs">{figure}{_rate_table(groups)}</div></div>')

    body.append("<h2>Distributions</h2><div class=\"figs\">")
    its = {"succeeded": [float(r["iterations"]) for r in rows if r.get("success") and isinstance(r.get("iterations"), (int, float))],
           "not succeeded": [float(r["iterations"]) for r in rows if not r.get("success") and isinstance(r.get("iterations"), (int, float))]}
    body.append(_img(histogram_figure(its, "iterations", integer=True), "iterations per sample"))
    if error:
        errs = {error: [e for r in rows for e in _errors_of(r, error)]}
        body.append(_img(histogram_figure(errs, error, goal), f"{error}: every value of every sample"))
    body.append(_img(histogram_figure({"wall s": walls}, "wall time per sample (s)"), "time per sample"))
    body.append("</div>")

    if error:
        against = report.get("against") or [k for k, v in factors.items() if v.get("numeric")]
        body.append(f"<h2>{esc(error)} against the factors</h2><div class=\"figs\">")
        body += [_img(scatter_figure(rows, name, error, goal), f"worst {error} per sample against {name}") for name in against]
        body.append("</div>")
        if goal is not None:
            all_errs = [e for r in rows for e in _errors_of(r, error)]
            within = sum(e <= goal for e in all_errs)
            body.append(f"<p>{within} of {len(all_errs)} values within {goal:g} ({(within / len(all_errs)) if all_errs else 0:.1%})" + (f"; worst {max(all_errs):.4g}" if all_errs else "") + "</p>")

    body.append(_worst(rows, error, int(report.get("worst", 10)), list(factors)))
    body.append(f"<footer>Built by spm-automation {esc(__version__)} (<code>spm sweep --report</code>) from the results table: {n} samples. Self-contained: no external resources.</footer>")
    title = esc(Path(meta.get("spec", "sweep")).name)
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
        f"<title>Sweep: {title}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n" + "\n".join(body) + "\n</main>\n</body>\n</html>\n"
    )


def _worst(rows: list[dict], error: str | None, count: int, factors: list[str]) -> str:
    """Samples that did not succeed first, then the largest errors."""
    def key(r):
        e = worst_error(r, error)
        return (bool(r.get("success")), -(e if e is not None else -1.0))

    chosen = sorted(rows, key=key)[:count]
    if not chosen:
        return ""
    shown = [f for f in factors if all(not isinstance(r.get(f), list) and fmt.is_compact(r.get(f), 40) for r in chosen)]
    head = ("<tr><th>sample</th>" + "".join(f"<th>{esc(f)}</th>" for f in shown) + "<th>status</th><th>reason</th><th>iterations</th>"
            + (f"<th>worst {esc(error)}</th>" if error else "") + "<th>wall</th></tr>")
    lines = []
    for r in chosen:
        cells = [f"<td>{_link(r)}</td>"] + [f"<td>{fmt.cell(r.get(f))}</td>" for f in shown]
        cells += [f"<td>{fmt.badge(r.get('status'))}</td>", f'<td class="small">{esc(fmt.value(r.get("reason"), 200))}</td>', f"<td>{fmt.cell(r.get('iterations'))}</td>"]
        if error:
            cells.append(f"<td>{fmt.cell(worst_error(r, error))}</td>")
        cells.append(f"<td>{esc(fmt.duration(r.get('wall_s')))}</td>")
        lines.append("<tr>" + "".join(cells) + "</tr>")
    return (f'<h2>Worst samples</h2><p class="muted">Not succeeded first, then by the largest {esc(error or "error")}; each links to its run report.</p>'
            f'<div class="scroll"><table class="grid small">{head}{"".join(lines)}</table></div>')
