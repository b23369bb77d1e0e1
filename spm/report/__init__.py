"""The self-contained HTML report of a run record (``DIR/report.html``).

It is built from the record alone (``events.jsonl``, ``summary.json`` and the images the events
name), so ``spm report DIR`` rebuilds it at any time, on any machine. The core knows no concrete
subtask: perception sections come from any event with an ``images`` mapping ({caption: path
relative to DIR}) or a ``series`` mapping ({name: [numbers or null]}), grouped by its ``subtask``
and ``iteration`` fields.

- :mod:`spm.report.load` reads the record, tolerating a cut or corrupt line;
- :mod:`spm.report.model` turns the events into the run, phases and subtasks the report shows;
- :mod:`spm.report.plot` draws line plots with OpenCV (PNG);
- :mod:`spm.report.timeline` draws state strips (inline SVG);
- :mod:`spm.report.embed` embeds images as PNG data URIs and picks the subset of a large run;
- :mod:`spm.report.sections` and :mod:`spm.report.html` assemble the page;
- :mod:`spm.report.build` ties them together: :func:`build_report`.
"""

from spm.report.build import REPORT_NAME, build_report
from spm.report.load import RecordError, ReportError

__all__ = ["REPORT_NAME", "RecordError", "ReportError", "build_report"]
