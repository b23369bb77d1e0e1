"""``build_report(DIR)``: read the record, write ``DIR/report.html`` (atomically)."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from pathlib import Path

from spm.report.html import render
from spm.report.load import ReportError, load_record
from spm.report.model import build_run
from spm.report.sections import Page

REPORT_NAME = "report.html"


class ReportWarning(UserWarning):
    """Something in the record could not be read or shown; the report was still written."""


def build_report(run_dir: Path, on_warning: Callable[[str], None] | None = None) -> Path:
    """Write ``run_dir/report.html`` from the record alone and return its path.

    Problems that still leave a report (a cut or corrupt events line, a missing summary, an image
    that cannot be read) are passed to ``on_warning`` (default: :func:`warnings.warn` with
    :class:`ReportWarning`) and listed at the top of the page. A folder without a readable record
    raises :class:`~spm.report.load.RecordError`; a report that cannot be written,
    :class:`~spm.report.load.ReportError`.
    """
    run_dir = Path(run_dir)
    warn = on_warning or (lambda message: warnings.warn(message, ReportWarning, stacklevel=3))
    record = load_record(run_dir)
    for message in record.warnings:
        warn(message)
    page = Page(run_dir, warn)
    text = render(build_run(record), page, record.warnings, record.summary is not None)
    out = run_dir / REPORT_NAME
    tmp = run_dir / (REPORT_NAME + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ReportError(f"{out}: cannot write the report: {exc.strerror or exc}") from None
    return out
