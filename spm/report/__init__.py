"""The self-contained HTML report of a run record (``DIR/report.html``).

It is built from the record alone (``events.jsonl``, ``summary.json`` and the images the events
name), so ``spm report DIR`` rebuilds it at any time, on any machine. The core knows no concrete
subtask: perception sections come from any event with an ``images`` mapping ({caption: path
relative to DIR}) or a ``series`` mapping ({name: [numbers or null]}), grouped by its ``subtask``
and ``iteration`` fields; an ``image_views`` mapping crops an image around its region and adds a
colour bar (:mod:`spm.report.views`). Events of any other type the report does not know (a plugin's
own ``ctx.record``) are listed per subtask and type, the first and last few of each with the count.
Iterations are numbered from 1, as the console numbers them.

- :mod:`spm.report.load` reads the record, tolerating a cut or corrupt line;
- :mod:`spm.report.model` turns the events into the run, phases and subtasks the report shows;
- :mod:`spm.report.plot` draws line plots with OpenCV (PNG);
- :mod:`spm.report.timeline` draws state strips (inline SVG);
- :mod:`spm.report.embed` embeds images as data URIs (cropped) and picks the subset of a large run;
- :mod:`spm.report.views` reads ``image_views`` (crop region, colour bar) and draws colour bars;
- :mod:`spm.report.operator_actions` shows the operator's actions of a console run (who, when, what)
  in a section of their own and as markers on the timelines;
- :mod:`spm.report.sections` and :mod:`spm.report.html` assemble the page;
- :mod:`spm.report.build` ties them together: :func:`build_report`.
"""

from spm.report.build import REPORT_NAME, build_report
from spm.report.load import RecordError, ReportError

__all__ = ["REPORT_NAME", "RecordError", "ReportError", "build_report"]
