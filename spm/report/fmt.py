"""Text for the page: compact values, durations, status badges. Everything returned as HTML is
escaped here; plain-text helpers (``value``, ``duration``) return unescaped text."""

from __future__ import annotations

from html import escape

from spm.report.model import number

STATUSES = ("succeeded", "failed", "aborted", "refused", "skipped")


def esc(text: object) -> str:
    return escape("" if text is None else str(text), quote=True)


def value(v: object, limit: int | None = None, digits: int = 4) -> str:
    """A compact, readable rendering of a JSON value (numbers to ``digits`` significant digits)."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    f = number(v)
    if f is not None:
        return str(int(f)) if isinstance(v, int) else f"{f:.{digits}g}"
    if isinstance(v, (list, tuple)):
        text = "[" + ", ".join(value(x, digits=digits) for x in v) + "]"
    elif isinstance(v, dict):
        text = "; ".join(f"{k} {value(x, digits=digits)}" for k, x in v.items())
    else:
        text = str(v)
    if limit is not None and len(text) > limit:
        return text[: limit - 1] + "…"
    return text


def is_compact(v: object, limit: int = 160) -> bool:
    """Short enough to show inline (a big profile or series is not)."""
    return len(value(v)) <= limit


def duration(s: float | None) -> str:
    if s is None:
        return "—"
    if s < 60:
        return f"{s:.2f} s" if s < 10 else f"{s:.1f} s"
    m, sec = divmod(s, 60)
    if m < 60:
        return f"{int(m)} min {sec:04.1f} s"
    h, m = divmod(m, 60)
    return f"{int(h)} h {int(m):02d} min {sec:02.0f} s"


def badge(status: str | None) -> str:
    cls = status if status in STATUSES else "other"
    return f'<span class="badge st-{cls}">{esc(status or "unknown")}</span>'


def kv_block(d: dict) -> str:
    """A dict as stacked ``key value`` lines (HTML)."""
    return "<br>".join(f'<span class="k">{esc(k)}</span> {esc(value(x))}' for k, x in d.items())


def cell(v: object, list_digits: int = 4) -> str:
    """A table cell's content (HTML); the numbers in a list to ``list_digits`` significant digits."""
    if isinstance(v, dict):
        return kv_block(v)
    return esc(value(v, digits=list_digits if isinstance(v, (list, tuple)) else 4))
