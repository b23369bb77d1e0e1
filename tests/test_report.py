"""The HTML run report: written by ``spm run`` (also for an aborted run), rebuilt by ``spm report``,
self-contained, tolerant of a cut or corrupt record, a subset of the images for a large run."""

from __future__ import annotations

import base64
import json
import re
import shutil

import cv2
import numpy as np
import pytest

from conftest import ROOT, SETUP, run_spm, workflow
from spm.cli.main import main
from spm.report import RecordError, build_report
from spm.report.embed import MAX_EMBEDDED_GROUPS, pick_subset
from spm.report.plot import line_plot, nice_ticks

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
    assert f"{n} iterations have images" in html and "images are embedded for" in html
    assert html.count("(not embedded)") == n - len(shown)  # the table still lists every iteration
    assert 'id="sub1-it0"' in html and f'id="sub1-it{n - 1}"' in html and 'id="sub1-it17"' in html  # first, last, refused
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
