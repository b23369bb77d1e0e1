"""The HTML run report: written by ``spm run`` (also for an aborted run), rebuilt by ``spm report``,
self-contained, tolerant of a cut or corrupt record, a subset of the images for a large run."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import time
import types

import cv2
import numpy as np
import pytest
from conftest import ROOT, SETUP, run_spm, workflow
from html_tree import parse

from spm.cli.main import main
from spm.hookspecs import hookimpl
from spm.model.workflow import StrictModel
from spm.plan.validate import validate_file
from spm.plugins import build_registry, new_plugin_manager
from spm.report import RecordError, build_report
from spm.report.embed import MAX_EMBEDDED_GROUPS, pick_subset
from spm.report.model import LOG_HEAD, LOG_TAIL, OPERATOR_HEAD, OPERATOR_TAIL
from spm.report.plot import line_plot, nice_ticks
from spm.report.sections import FIELD_CHARS, STRIP_SLOTS
from spm.report.views import MIN_MARGIN_PX, ColourBar, image_view
from spm.run.engine import Engine
from spm.subtask import SubtaskPlugin, SubtaskRun

SCENE_SETUP = (ROOT / "workflows" / "cholecystectomy.yaml").read_text().split("\nsetup:\n", 1)[1]

# The cholecystectomy's scene, cut short: the dissection stops after two iterations (aborted, with a
# safe stop); the subtasks after it are skipped. Names with markup check the escaping.
SHORT = """spm: 1
procedure:
  id: short_dissection
  name: 'Calot <triangle> & "short" dissection'
  phases:
    - id: prepare
      subtasks:
        - id: look
          name: Look <here>
          performed_by: surgeon
    - id: dissect
      subtasks:
        - id: retract
          type: retraction
          arm: psm2
          params: {grasp_point_mm: [45, -15, -110], pull_mm: [0, 8, 8], approach_offset_mm: 20, speed_mm_s: 15}
        - id: dissect_layers
          type: blunt_dissection
          arm: psm1
          after: [retract]
          params:
            retractor: retract
            camera: stereo
            line: {start_px: [219, 241], end_px: [420, 238]}
            target_depth_mm: 4
            exposed_fraction: 0.85
            max_iterations: 2
            depth_range_mm: [290, 420]
        - id: inspect
          performed_by: surgeon
          after: [dissect_layers]
    - id: close
      subtasks:
        - id: close_ports
          performed_by: surgeon
setup:
""" + SCENE_SETUP

STATUS = {"look": "succeeded", "retract": "succeeded", "dissect_layers": "aborted", "inspect": "skipped", "close_ports": "skipped"}


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    wf = base / "short.yaml"
    wf.write_text(SHORT)
    out = base / "run"
    res = run_spm("run", wf, "--out", out, "--seed", "3")
    assert res.code == 1, res.err  # the dissection aborts: max_iterations
    assert f"report: {out / 'report.html'}" in res.out
    (out / "console.txt").write_text(res.out)  # what the console printed, for the numbering
    return out


def status_rows(html: str) -> dict[str, str]:
    """subtask id -> status, from the SPM hierarchy table."""
    table = html[html.index('<table class="grid spm">') :]
    table = table[: table.index("</table>")]
    rows = {}
    for row in table.split("<tr>"):
        m = re.search(r'<td class="indent">(?:<a [^>]*>)?([^<]+)<.*?badge st-(\w+)', row)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def test_spm_run_writes_a_self_contained_report(record):
    html = (record / "report.html").read_text()
    assert status_rows(html) == STATUS
    summary = json.loads((record / "summary.json").read_text())
    assert {s["id"]: s["status"] for s in summary["subtasks"]} == STATUS
    # embedded images that decode: 3 iterations x (left image, disparity, depth plot) + 2 trend plots
    uris = re.findall(r'src="data:image/(?:png|jpeg);base64,([A-Za-z0-9+/=]+)"', html)
    assert len(uris) >= 3 * 3 + 2
    assert all(cv2.imdecode(np.frombuffer(base64.b64decode(u), np.uint8), cv2.IMREAD_COLOR) is not None for u in uris[:4])
    # the state timeline of the dissection, with its states
    svgs = re.findall(r'<svg class="strip".*?</svg>', html, re.S)
    assert len(svgs) >= 4  # run, retract, dissect_layers and its first cycle
    assert any(">approach<" in s and ">penetrate<" in s for s in svgs)
    # self-contained: nothing fetched from anywhere
    for outside in ("http://", "https://", 'src="images/', "<script", "<link", "url("):
        assert outside not in html
    # escaped text, the reason, the safe stop, the iteration table, the perception fields
    assert "Calot &lt;triangle&gt; &amp; &quot;short&quot; dissection" in html and "<triangle>" not in html
    assert "Look &lt;here&gt;" in html
    assert "not exposed after 2 iterations (max_iterations)" in html
    assert "safe_stop</span>" in html and "Iterations (3)" in html
    assert "groove_<wbr>depth_<wbr>before_<wbr>mm" in html and "groove depth along the profile (mm)" in html
    assert "left image: line, profile and target" in html and "confidence" in html


def test_spm_report_rebuilds_it_identically(record, capsys):
    before = (record / "report.html").read_bytes()
    res = run_spm("report", record)
    assert res.code == 0 and res.err == "", res.err
    assert res.out.strip() == str(record / "report.html")
    assert (record / "report.html").read_bytes() == before
    assert main(["report", str(record), "--open-path"]) == 0
    assert capsys.readouterr().out.strip() == (record / "report.html").resolve().as_uri()


def test_a_cut_record_still_gives_a_report_and_a_warning(record, tmp_path):
    cut = tmp_path / "cut"
    shutil.copytree(record, cut)
    (cut / "report.html").unlink()
    (cut / "summary.json").unlink()  # as after a crash
    lines = (cut / "events.jsonl").read_text().splitlines(keepends=True)
    (cut / "events.jsonl").write_text("".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])
    res = run_spm("report", cut)
    assert res.code == 0
    assert f"events.jsonl:{len(lines)}: not valid JSON" in res.err and "cut off" in res.err
    assert "no summary.json" in res.err and "Traceback" not in res.err
    html = (cut / "report.html").read_text()
    assert status_rows(html) == STATUS  # derived from the events
    assert "badge st-other" in html and "ends without run_end" in html  # the run's own status is unknown
    assert f"events.jsonl:{len(lines)}" in html  # the warning is on the page too


def test_a_corrupt_line_is_skipped_by_name(record, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(record, bad)
    lines = (bad / "events.jsonl").read_text().splitlines(keepends=True)
    lines[4] = "{this is not json\n"
    (bad / "events.jsonl").write_text("".join(lines))
    warnings: list[str] = []
    build_report(bad, on_warning=warnings.append)
    assert len(warnings) == 1 and "events.jsonl:5: not valid JSON" in warnings[0] and "cut off" not in warnings[0]
    assert status_rows((bad / "report.html").read_text()) == STATUS


def test_bad_folders_are_clear_errors(tmp_path, capsys):
    res = run_spm("report", tmp_path / "nope")
    assert res.code == 2 and "spm: error:" in res.err and "no such folder" in res.err and "Traceback" not in res.err
    assert main(["report", str(tmp_path)]) == 2
    assert "no events.jsonl: not a run record folder" in capsys.readouterr().err
    (tmp_path / "events.jsonl").write_text("")
    with pytest.raises(RecordError, match="empty"):
        build_report(tmp_path)
    (tmp_path / "events.jsonl").write_text("garbage\n")
    with pytest.raises(RecordError, match="no readable event"):
        build_report(tmp_path)


def _png(path, value: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((8, 8, 3), value, np.uint8))


def test_a_large_run_embeds_a_subset_and_says_so(tmp_path):
    n = 55
    events = [
        {"seq": 1, "type": "run_start", "t_sim_s": 0.0, "t_wall_s": 0.0, "procedure": "p", "backend": "x", "seed": 1,
         "phases": [{"id": "ph", "subtasks": [{"id": "loop", "type": "looping", "arm": "a1"}]}]},
        {"seq": 2, "type": "state", "t_sim_s": 0.0, "subtask": "loop", "state": "work"},
    ]
    for i in range(n):
        _png(tmp_path / "images" / f"it{i}.png", i)
        status = "refused" if i == 17 else "ok"
        events.append({"seq": len(events) + 1, "type": "seen", "t_sim_s": float(i), "subtask": "loop", "iteration": i, "status": status,
                       "images": {"view": f"images/it{i}.png"}, "series": {"signal": [i, None, float("nan"), 2 * i]}})
        events.append({"seq": len(events) + 1, "type": "iteration", "t_sim_s": i + 0.5, "subtask": "loop", "iteration": i, "score_mm": i / 10})
    events.append({"seq": len(events) + 1, "type": "seen", "t_sim_s": 60.0, "subtask": "loop", "images": {"escape": "../outside.png", "gone": "images/nope.png"}})
    events.append({"seq": len(events) + 1, "type": "state", "t_sim_s": 60.0, "subtask": "loop", "source": "work", "trigger": "finish", "state": "done"})
    events.append({"seq": len(events) + 1, "type": "subtask_end", "t_sim_s": 60.0, "subtask": "loop", "status": "succeeded", "iterations": n, "duration_s": 60.0})
    events.append({"seq": len(events) + 1, "type": "run_end", "t_sim_s": 60.0, "t_wall_s": 1.0, "status": "succeeded", "reason": None})
    _png(tmp_path.parent / "outside.png", 9)
    (tmp_path / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    warnings: list[str] = []
    html = build_report(tmp_path, on_warning=warnings.append).read_text()
    shown = re.findall(r'<img src="data:image/(?:png|jpeg);base64,[^"]+" alt="view">', html)
    assert len(shown) == len(pick_subset(n, always=(17,))) and MAX_EMBEDDED_GROUPS <= len(shown) < n
    kept = parse(html).find("p", "kept").text()
    assert kept.startswith(f"images kept for {len(shown)} of {n} iterations on this page") and f"has them for {n}" in kept
    assert html.count("(not embedded)") == n - len(shown)  # the table still lists every iteration
    assert 'id="sub1-it1"' in html and f'id="sub1-it{n}"' in html and 'id="sub1-it18"' in html  # first, last, refused (numbered from 1)
    assert "badge st-skipped" not in html and status_rows(html) == {"loop": "succeeded"}
    assert any("outside the record folder" in w for w in warnings) and any("no such image" in w for w in warnings)


def test_a_report_failure_never_changes_the_exit_code(tmp_path, monkeypatch, capsys):
    import spm.report

    def broken(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(spm.report, "build_report", broken)
    wf = tmp_path / "wf.yaml"
    wf.write_text(workflow("id: p\nphases:\n  - id: a\n    subtasks:\n      - id: s\n        performed_by: surgeon\n", SETUP))
    assert main(["run", str(wf), "--out", str(tmp_path / "run"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "the run report was not written: RuntimeError: disk on fire" in err
    assert (tmp_path / "run" / "summary.json").is_file() and not (tmp_path / "run" / "report.html").exists()


def test_line_plots_and_ticks():
    plot = line_plot({"a": [1, None, 3, float("nan"), 5, 6], "b": [0, 0, 0]})
    img = cv2.imdecode(np.frombuffer(plot.png, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (plot.height, plot.width, 3) and [n for n, _ in plot.legend] == ["a", "b"]
    assert line_plot({"empty": [None, float("inf")]}) is None and line_plot({}) is None
    assert line_plot({"flat": [2.0, 2.0]}) is not None
    assert nice_ticks(0, 10) == [0, 2, 4, 6, 8, 10]
    assert nice_ticks(0, 1, 8, integer=True) == [0, 1]


# ---------------------------------------------------------------------- iterations as the console numbers them
def _subtask_section(tree, subtask_id: str):
    return next(s for s in tree.find_all("section", "subtask") if s.find("h3").text().startswith(subtask_id + " "))


def test_iterations_are_numbered_as_the_console_numbers_them(record):
    console = [int(n) for n in re.findall(r"dissect_layers iteration (\d+)", (record / "console.txt").read_text())]
    assert console == [1, 2]  # Progress prints event['iteration'] + 1
    section = _subtask_section(parse((record / "report.html").read_text()), "dissect_layers")
    table = section.find("table", "iters")
    numbers = [int(r[0]) for r in table.rows() if r and r[0].isdigit()]
    assert numbers == [1, 2, 3]  # two iterations and the check that ended the loop
    by_number = {int(r[0]): r for r in table.rows() if r and r[0].isdigit()}
    its = [e for e in (json.loads(line) for line in (record / "events.jsonl").read_text().splitlines()) if e["type"] == "iteration"]
    for e in its:  # the row numbered as the console numbers it holds that event's values
        assert f"{e['groove_depth_after_mm']:.4g}" in by_number[e["iteration"] + 1]
    titles = [h.text() for h in section.find_all("h5")]
    assert [t.split(" · ")[0] for t in titles] == ["iteration 1", "iteration 2", "iteration 3"]
    a = section.attrs["id"]
    assert [g.attrs["id"] for g in section.find_all("div", "group")] == [f"{a}-it1", f"{a}-it2", f"{a}-it3"]
    assert [link.attrs["href"] for link in table.find_all("a")] == [f"#{a}-it1", f"#{a}-it2", f"#{a}-it3"]
    assert section.find("p", "kept").text() == "images kept for 3 of 3 iterations"


def test_the_iteration_table_wraps_inside_its_own_box(record):
    """No cell of the table may refuse to wrap (that is what pushed it past the page), and the
    table sits in a box that scrolls on its own if it is still too wide."""
    html = (record / "report.html").read_text()
    css = parse(html).find("style").text()
    rules = dict(re.findall(r"([^{}]+)\{([^}]*)\}", css))
    for selector, body in rules.items():
        if ".iters td" in selector and "nowrap" in body:
            assert all(part.strip().startswith((".iters td:first-child", ".iters td:nth-child(2)")) for part in selector.split(",")), selector
    assert "overflow-x: auto" in rules[" .scroll "] or "overflow-x: auto" in next(b for s, b in rules.items() if s.strip() == ".scroll")
    table = _subtask_section(parse(html), "dissect_layers").find("table", "iters")
    assert "scroll" in table.parent.classes
    # vectors in the table to 3 significant digits: [-37.41, -30.09, -121.8] became [-37.4, -30.1, -122]
    cells = [c for r in table.rows() for c in r if c.startswith("[")]
    assert cells and all(len(x.strip(" []").lstrip("-").replace(".", "").lstrip("0")) <= 3 for c in cells for x in c.split(","))


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
MEASURE = """<script>document.body.setAttribute("data-measured", JSON.stringify({page: document.documentElement.scrollWidth,
  boxes: [...document.querySelectorAll(".scroll")].map(d => [d.scrollWidth, d.clientWidth])}))</script></body>"""


@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("SPM_REQUIRE_BROWSER"), reason="no Chromium to lay the page out (make browser)")
def test_the_page_fits_a_laptop_screen_in_a_real_browser(record, tmp_path):
    """Laid out by headless Chromium at 1366 px: the page has no horizontal overflow and the
    iteration table fits its box (the measuring script goes into a copy: the report has none).
    ``.ci/run`` sets ``SPM_REQUIRE_BROWSER``, so there a missing browser fails instead of skipping."""
    assert CHROMIUM is not None, "SPM_REQUIRE_BROWSER is set and there is no chromium on PATH (make browser)"
    copy = tmp_path / "measure.html"
    copy.write_text((record / "report.html").read_text().replace("</body>", MEASURE))
    out = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--window-size=1366,900",
                          "--virtual-time-budget=5000", "--dump-dom", copy.as_uri()], capture_output=True, text=True, timeout=120)
    found = re.search(r'data-measured="([^"]+)"', out.stdout)
    assert found, out.stderr[-2000:]
    measured = json.loads(found.group(1).replace("&quot;", '"'))
    assert measured["page"] <= 1366
    assert measured["boxes"] and all(scroll <= client for scroll, client in measured["boxes"]), measured


# ---------------------------------------------------------------------- a plugin's own events
class _LogParams(StrictModel):
    ticks: int = 0


class _LogRun(SubtaskRun):
    def do_work(self) -> str:
        self.ctx.record("my_event", value_mm=1.5, note="<b>x</b>")
        self.ctx.record("big_field", samples=list(range(2000)), label='"><script>alert(1)</script>', **{"<i>key</i>": 1})
        for i in range(self.ctx.params.ticks):
            self.ctx.record("tick", iteration=i // 10, i=i)
        return "finished"


class _LogPlugin(SubtaskPlugin):
    name = "event_logger"
    summary = "records its own events"
    Params = _LogParams
    needs_arm = False
    states = ["work"]
    transitions = [{"trigger": "finished", "source": "work", "dest": "done"}]
    initial = "work"
    run_class = _LogRun


def _run_logger(tmp_path, ticks: int):
    module = types.ModuleType("inline_event_logger")
    module.spm_register_subtasks = hookimpl(lambda register: register(_LogPlugin()))
    pm = new_plugin_manager(load_entry_points=False)
    pm.register(module, name="inline_event_logger")
    wf = tmp_path / "w.yaml"
    wf.write_text(workflow(f"""
        id: logging
        phases:
          - id: p
            subtasks:
              - id: log_things
                type: event_logger
                params: {{ticks: {ticks}}}
        """))
    out = tmp_path / "run"
    assert Engine(validate_file(wf, registry=build_registry(pm)), out).run().exit_code == 0
    return out


def _log(section, kind: str):
    """The <details> of one recorded event type."""
    return next(d for d in section.find_all("details", "log") if d.find("summary").find("span", "tag").text() == kind)


def test_a_plugins_own_events_appear_escaped_and_cut(tmp_path):
    out = _run_logger(tmp_path, ticks=3)
    html = build_report(out).read_text()
    section = _subtask_section(parse(html), "log_things")
    mine = _log(section, "my_event")
    assert "open" in mine.attrs  # a plugin's type is shown unfolded
    rows = mine.find("table").rows()
    assert rows[0] == ["#", "t (s)", "value_mm", "note"]
    event = next(e for e in (json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()) if e["type"] == "my_event")
    assert rows[1] == ["1", f"{event['t_sim_s']:.4g}", "1.5", "<b>x</b>"]  # the markup is text ...
    assert not mine.find_all("b") and "&lt;b&gt;x&lt;/b&gt;" in html  # ... never an element
    big = _log(section, "big_field")
    assert not big.find_all("script") and not parse(html).find_all("script")
    assert big.find("table").rows()[0][2:] == ["samples", "label", "<i>key</i>"] and not big.find_all("i")
    cell = big.find("table").rows()[1][2]
    full = "[" + ", ".join(map(str, range(2000))) + "]"
    assert cell.startswith(full[:FIELD_CHARS] + "…") and f"(cut: {len(full):,} characters)" in cell
    ticks = _log(section, "tick").find("table").rows()
    assert [r[0] for r in ticks[1:]] == ["1", "2", "3"] and ticks[1][2] == "1"  # iteration 0 shown as 1
    assert "1 event ·" in mine.find("summary").text() and "left out" not in section.text()


def test_200000_plugin_events_cost_a_few_rows(tmp_path):
    n = 200_000
    out = _run_logger(tmp_path, ticks=n)
    assert sum(1 for _ in (out / "events.jsonl").open()) > n
    started = time.monotonic()
    path = build_report(out)
    took = time.monotonic() - started
    assert took < 60, took  # minutes before the bound; seconds now (most of it reading the JSON lines)
    assert path.stat().st_size < 200_000
    tick = _log(_subtask_section(parse(path.read_text()), "log_things"), "tick")
    rows = tick.find("table").rows()[1:]
    left = n - LOG_HEAD - LOG_TAIL
    assert len(rows) == LOG_HEAD + 1 + LOG_TAIL
    assert [r[0] for r in rows[:LOG_HEAD]] == [str(i + 1) for i in range(LOG_HEAD)]
    assert rows[LOG_HEAD] == [f"… {left:,} tick events left out (#{LOG_HEAD + 1} – #{n - LOG_TAIL:,}) …"]
    assert [r[0] for r in rows[LOG_HEAD + 1:]] == [f"{i:,}" for i in range(n - LOG_TAIL + 1, n + 1)]
    assert rows[-1][3] == str(n - 1)  # the last event's own field
    assert f"{n:,} events" in tick.find("summary").text() and f"{left:,} left out" in tick.find("summary").text()


def test_a_machine_that_spun_100000_times_gives_a_small_report(tmp_path):
    """The spin of issue 14 (a handler returning a trigger that loops): every state visit is in
    the totals, the strip draws at most one segment per slot, the change list is cut."""
    visits = 100_000
    events = [{"type": "run_start", "t_sim_s": 0.0, "procedure": "p", "phases": [{"id": "ph", "subtasks": [{"id": "spin", "type": "spinner"}]}]}]
    for i in range(visits):
        events.append({"type": "state", "t_sim_s": i * 1e-4, "subtask": "spin", "source": None if i == 0 else "ab"[i % 2 == 0],
                       "trigger": None if i == 0 else "refuse", "state": "ab"[i % 2]})
    events += [{"type": "subtask_end", "t_sim_s": 10.0, "subtask": "spin", "status": "failed", "reason": "did not terminate"},
               {"type": "run_end", "t_sim_s": 10.0, "t_wall_s": 70.0, "status": "failed"}]
    (tmp_path / "events.jsonl").write_text("".join(json.dumps({"seq": i + 1, **e}) + "\n" for i, e in enumerate(events)))
    path = build_report(tmp_path, on_warning=lambda message: None)
    assert path.stat().st_size < 300_000
    section = _subtask_section(parse(path.read_text()), "spin")
    strip = section.find("svg", "strip")
    assert 2 <= len(strip.find_all("rect")) <= STRIP_SLOTS + 1  # + the background
    chips = section.find("p", "chips").text()
    assert f"a ×{visits // 2}" in chips and f"b ×{visits // 2}" in chips
    changes = section.find("details").find("table").rows()
    assert len(changes) == 1 + 200 + 1 + 50 and "state changes left out" in changes[201][0]


# ---------------------------------------------------------------------- image views: crop and colour bar
def _image_record(tmp_path, views: dict) -> tuple:
    """A record with one perception event: a 640 x 480 'disparity' image coloured by JET from 10
    px (left edge) to 60 px (right edge), a line drawn across it, and ``views`` for it."""
    (tmp_path / "images").mkdir()
    ramp = np.tile(np.linspace(0, 255, 640).astype(np.uint8), (480, 1))
    img = cv2.applyColorMap(ramp, cv2.COLORMAP_JET)
    cv2.line(img, (220, 240), (420, 238), (255, 255, 255), 2)
    cv2.imwrite(str(tmp_path / "images" / "d.png"), img)
    events = [
        {"seq": 1, "type": "run_start", "t_sim_s": 0.0, "procedure": "p", "phases": [{"id": "ph", "subtasks": [{"id": "look", "type": "looking"}]}]},
        {"seq": 2, "type": "perception", "t_sim_s": 1.0, "subtask": "look", "iteration": 0, "status": "ok",
         "images": {"disparity": "images/d.png"}, "image_views": views},
        {"seq": 3, "type": "run_end", "t_sim_s": 2.0, "status": "succeeded"},
    ]
    (tmp_path / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    warnings: list[str] = []
    tree = parse(build_report(tmp_path, on_warning=warnings.append).read_text())
    return tree.find("figure"), [w for w in warnings if "summary.json" not in w]


def _decode(img_node):
    data = base64.b64decode(img_node.attrs["src"].split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def test_an_image_is_cropped_around_its_line_and_has_its_colour_bar(tmp_path):
    line = [[220.0, 240.0], [320.0, float("nan")], [420.0, 238.0]]
    view = image_view(around_px=line, colour_bar=ColourBar("disparity", "px", 10.0, 60.0, "jet", "black: no disparity"))
    assert view["region_px"] == [220.0, 238.0, 420.0, 240.0]
    figure, warnings = _image_record(tmp_path, {"disparity": view})
    assert warnings == []
    image, bar = figure.find_all("img")
    crop = _decode(image)
    margin = max(MIN_MARGIN_PX, 0.3 * 200)
    assert crop.shape[1] == pytest.approx(200 + 2 * margin, abs=3) and crop.shape[0] == pytest.approx(2 + 2 * margin, abs=3)
    assert crop.shape[1] < 640 and crop.shape[0] < 480
    # the crop holds the line: a white row across its middle
    middle = crop[crop.shape[0] // 2 - 3 : crop.shape[0] // 2 + 3]
    assert (middle.min(axis=2) > 200).any(axis=0).mean() > 0.5
    caption = figure.find("figcaption").text()
    assert "(cropped: u 160–480, v 178–300 px of 640 × 480)" in caption
    assert "colour disparity 10 – 60 px, left to right; black: no disparity" in caption
    # the bar: JET from its left end (10 px) to its right end (60 px), as wide as the image is shown
    pixels = _decode(bar)
    assert int(bar.attrs["width"]) == int(image.attrs["width"]) == pixels.shape[1]
    jet = cv2.applyColorMap(np.array([[0, 255]], np.uint8), cv2.COLORMAP_JET)[0]
    row = pixels[4]
    coloured = np.flatnonzero(np.abs(row.astype(int) - 255).sum(axis=1) > 30)
    assert np.abs(row[coloured[0] + 1].astype(int) - jet[0]).max() < 40 and np.abs(row[coloured[-1] - 1].astype(int) - jet[1]).max() < 40
    assert "colour bar: disparity 10 – 60 px" in bar.attrs["alt"]


def test_a_view_the_report_cannot_use_is_a_warning_and_the_image_is_whole(tmp_path):
    figure, warnings = _image_record(tmp_path, {"disparity": {"region_px": [5, 5, 1], "colour_bar": {"range": [1, 2], "colormap": "sparkly"}}})
    assert len(warnings) == 2 and all("image 'disparity': image_views:" in w and "shown whole and plain" in w for w in warnings)
    assert any("region_px must be [u0, v0, u1, v1]" in w for w in warnings) and any("'sparkly' is not an OpenCV colour map" in w for w in warnings)
    images = figure.find_all("img")
    assert len(images) == 1 and _decode(images[0]).shape[:2] == (480, 640)
    assert "cropped" not in figure.text() and "colour" not in figure.find("figcaption").text()


# ---------------------------------------------------------------------- the operator's actions (spm run --console)
def _console_record(tmp_path) -> list[dict]:
    """A console run's record as the engine and the subtasks write it: the operator pauses, the run
    holds and resumes, a mark is refused then taken, a hand-over is confirmed and the run stopped;
    names and reasons with markup check the escaping."""
    def at(t: float, wall: str) -> dict:
        return {"t_sim_s": t, "t_wall_s": t + 5.0, "wall_time": f"2025-03-01T10:00:{wall}+00:00"}

    events = [
        {"type": "run_start", **at(0.0, "00.000"), "procedure": "p", "phases": [{"id": "ph", "subtasks": [
            {"id": "dissect", "type": "blunt_dissection", "arm": "psm1"}, {"id": "inspect"}]}]},
        {"type": "subtask_start", **at(1.0, "01.000"), "subtask": "dissect", "subtask_type": "blunt_dissection", "arm": "psm1"},
        {"type": "state", **at(1.0, "01.000"), "subtask": "dissect", "source": None, "trigger": None, "state": "perceive"},
        {"type": "operator", **at(2.0, "02.100"), "action": "pause", "who": "<b>Dr. Smith</b>"},
        {"type": "paused", **at(2.0, "02.200"), "subtask": "dissect", "arms": ["psm1", "psm2"]},
        {"type": "operator", **at(2.0, "09.500"), "action": "resume", "who": "<b>Dr. Smith</b>"},
        {"type": "resumed", **at(2.0, "09.600"), "subtask": "dissect"},
        {"type": "operator_mark_refused", **at(3.0, "12.000"), "subtask": "dissect", "kind": "line", "request": 1, "who": "ana & <i>co</i>",
         "pixels": [[10, 10], [11, 10]], "reason": "<script>alert(1)</script> too short"},
        {"type": "operator_mark", **at(4.0, "20.000"), "subtask": "dissect", "kind": "line", "request": 2, "who": "ana & <i>co</i>",
         "when": "2025-03-01T10:00:19.500+00:00", "frame": "images/f.png", "pixels": [[219, 241], [420, 238]]},
        {"type": "state", **at(5.0, "21.000"), "subtask": "dissect", "source": "perceive", "trigger": "go", "state": "done"},
        {"type": "subtask_end", **at(6.0, "22.000"), "subtask": "dissect", "status": "succeeded", "iterations": 1},
        {"type": "hand_over", **at(6.0, "22.000"), "subtask": "inspect"},
        {"type": "operator", **at(7.0, "30.000"), "action": "confirm_hand_over", "who": "bob", "subtask": "inspect"},
        {"type": "subtask_end", **at(7.0, "30.100"), "subtask": "inspect", "status": "succeeded"},
        {"type": "operator", **at(8.0, "31.000"), "action": "stop", "who": "bob"},
        {"type": "run_end", **at(8.0, "31.100"), "status": "aborted", "reason": "stopped by the operator (bob) from the console"},
    ]
    (tmp_path / "events.jsonl").write_text("".join(json.dumps({"seq": i + 1, **e}) + "\n" for i, e in enumerate(events)))
    return events


def test_the_operators_actions_have_a_section_and_markers_escaped(tmp_path):
    events = _console_record(tmp_path)
    html = build_report(tmp_path, on_warning=lambda message: None).read_text()
    tree = parse(html)
    h2 = next(h for h in tree.find_all("h2") if h.text() == "Operator actions")
    assert h2.attrs["id"] == "operator"
    rows = tree.find("table", "operator").rows()
    assert rows[0] == ["#", "t (s)", "when (UTC)", "who", "subtask", "what", "details"]
    assert [r[3:6] for r in rows[1:]] == [
        ["<b>Dr. Smith</b>", "dissect", "paused the run"],
        ["—", "dissect", "the run paused: every arm holds"],
        ["<b>Dr. Smith</b>", "dissect", "resumed the run"],
        ["—", "dissect", "the run resumed"],
        ["ana & <i>co</i>", "dissect", "the line refused: <script>alert(1)</script> too short"],
        ["ana & <i>co</i>", "dissect", "marked the line"],
        ["bob", "inspect", "confirmed the hand-over"],
        ["bob", "—", "stopped the run"],
    ]
    operator_events = [e for e in events if e["type"] in ("operator", "paused", "resumed", "operator_mark", "operator_mark_refused")]
    assert [r[1] for r in rows[1:]] == [f"{e['t_sim_s']:.4g}" for e in operator_events]
    assert rows[1][2] == "2025-03-01T10:00:02.100+00:00"  # when the operator clicked
    assert rows[6][2] == "2025-03-01T10:00:19.500+00:00"  # the mark's own time, not the event's
    assert rows[2][6] == "arms [psm1, psm2]" and rows[6][6] == "request 2 · frame images/f.png · pixels [[219, 241], [420, 238]]"
    # the record's markup is text, never an element
    assert not tree.find_all("script") and not tree.find("table", "operator").find_all("b") and not tree.find("table", "operator").find_all("i")
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html and "&lt;b&gt;Dr. Smith&lt;/b&gt;" in html
    # on the run's timeline: a marker per action (the stop after the last subtask too), its tooltip who and what
    titles = [g.find("title").text() for g in tree.find("header").find("svg", "strip").find_all("g")]
    assert titles == ["<b>Dr. Smith</b>: paused the run (t = 2.00 s)", "the run paused: every arm holds (t = 2.00 s)",
                      "<b>Dr. Smith</b>: resumed the run (t = 2.00 s)", "the run resumed (t = 2.00 s)",
                      "ana & <i>co</i>: the line refused: <script>alert(1)</script> too short (t = 3.00 s)",
                      "ana & <i>co</i>: marked the line (t = 4.00 s)", "bob: confirmed the hand-over (t = 7.00 s)", "bob: stopped the run (t = 8.00 s)"]
    # on the subtask's state strip: its own actions; the subtask link leads to its section
    section = _subtask_section(tree, "dissect")
    assert len(section.find("svg", "strip").find_all("g")) == 6
    assert tree.find("table", "operator").find("a").attrs["href"] == "#" + section.attrs["id"]
    # shown in their own place, not again among the generic recorded events
    assert not [d for d in tree.find_all("details", "log") if d.find("summary").find("span", "tag").text().startswith(("operator", "paused", "resumed"))]


def test_a_record_without_operator_actions_has_no_such_section(tmp_path):
    events = [{"seq": 1, "type": "run_start", "t_sim_s": 0.0, "procedure": "p", "phases": []},
              {"seq": 2, "type": "run_end", "t_sim_s": 1.0, "status": "succeeded"}]
    (tmp_path / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    html = build_report(tmp_path, on_warning=lambda message: None).read_text()
    assert "Operator actions" not in html and 'class="grid small log operator"' not in html


def test_a_flood_of_operator_events_is_listed_head_and_tail(tmp_path):
    n = OPERATOR_HEAD + OPERATOR_TAIL + 1000
    events = [{"seq": 1, "type": "run_start", "t_sim_s": 0.0, "procedure": "p", "phases": []}]
    events += [{"seq": i + 2, "type": "operator", "t_sim_s": i * 1e-3, "action": "pause" if i % 2 == 0 else "resume", "who": f"op{i}"} for i in range(n)]
    (tmp_path / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    tree = parse(build_report(tmp_path, on_warning=lambda message: None).read_text())
    rows = tree.find("table", "operator").rows()[1:]
    assert len(rows) == OPERATOR_HEAD + 1 + OPERATOR_TAIL
    assert rows[0][3] == "op0" and rows[OPERATOR_HEAD - 1][0] == f"{OPERATOR_HEAD:,}"
    assert rows[OPERATOR_HEAD] == [f"… 1,000 operator actions left out (#{OPERATOR_HEAD + 1:,} – #{OPERATOR_HEAD + 1000:,}) …"]
    assert rows[-1][0] == f"{n:,}" and rows[-1][3] == f"op{n - 1}"
