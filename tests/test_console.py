"""The surgeon's console (``spm run --console``) driven in a real headless Chromium (Debian's, through
Playwright): the token, one commanding page, the line marked on the live image (and refused with
the reason, then marked again), a hand-over confirmed, pause and resume, stop mid-penetration and its
safe stop in the record, and the line marked again after the scene jumped too far to track it. The run is the real CLI in a subprocess on the dry-run backend."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from conftest import ROOT, events, run_spm

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
playwright_api = (
    pytest.importorskip("playwright.sync_api", reason="the console extra (pip install -e '.[test]') brings Playwright")
    if not os.environ.get("SPM_REQUIRE_BROWSER")
    else __import__("playwright.sync_api", fromlist=["sync_playwright"])
)

GOOD_LINE = [(219, 241), (420, 238)]
"""Where the phantom's dissection line lies in the 640x480 left image (as in workflows/cholecystectomy.yaml)."""
GRASP = (285, 188)
"""Where the lib's grasp point [45, -15, -110] mm (psm2 base) is seen: (-10, -15, 350) mm in the camera."""
NO_DEPTH = (20, 20)
"""Black background outside the phantom: no stereo depth."""
BAD_LINE = [(4, 240), (60, 240)]
"""Too near the left border: the right camera cannot see it, the profile's band leaves the image."""


def small_workflow(tmp: Path, real_time_factor: float | None = None, penetration_speed_mm_s: float | None = None) -> Path:
    """workflows/cholecystectomy_operator.yaml cut to one hand-over and the Calot phase, with an
    exposure reached in a few iterations (a short run for CI); the dry run paced at
    ``real_time_factor`` and the dissector pushing in at ``penetration_speed_mm_s`` if given."""
    text = (ROOT / "workflows" / "cholecystectomy_operator.yaml").read_text()
    start, calot, clip, setup = (text.index(k) for k in ("  phases:", "    - id: calot_triangle_dissection", "    - id: clipping_and_cutting", "setup:"))
    head = "  phases:\n    - id: preparation\n      subtasks:\n        - id: dock_robot\n          name: Dock the arms\n          performed_by: surgeon\n"
    body = text[:start] + head + text[calot:clip] + text[setup:]
    body = body.replace("- use: lib/calot.yaml#", f"- use: {ROOT / 'workflows' / 'lib' / 'calot.yaml'}#")
    body = body.replace("target_depth_mm: 5 ", "target_depth_mm: 2.5 ").replace("exposed_fraction: 0.85", "exposed_fraction: 0.15")
    assert "line: operator" in body and "grasp_point_mm: operator" in body and "target_depth_mm: 2.5" in body
    if real_time_factor is not None:
        body = body.replace("      tracking_noise_mm: 0.05\n", f"      tracking_noise_mm: 0.05\n      real_time_factor: {real_time_factor}\n")
        assert f"real_time_factor: {real_time_factor}" in body
    if penetration_speed_mm_s is not None:
        body = body.replace("penetration_speed_mm_s: 2\n", f"penetration_speed_mm_s: {penetration_speed_mm_s}\n")
        assert f"penetration_speed_mm_s: {penetration_speed_mm_s}" in body
    path = tmp / "operator.yaml"
    path.write_text(body)
    return path


class ConsoleRun:
    """``spm run WORKFLOW --console`` in a subprocess; :attr:`url` is the page's (with the token)."""

    def __init__(self, workflow: Path, out: Path):
        self.out = out
        self.proc = subprocess.Popen([sys.executable, "-m", "spm.cli.main", "run", str(workflow), "--console", "--out", str(out)],
                                     cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.url = None
        for line in self.proc.stdout:
            if line.startswith("console: "):
                self.url = line.split(" ", 1)[1].strip()
                break
        assert self.url is not None, self.proc.stderr.read()
        assert self.url.startswith("http://127.0.0.1:") and "token=" in self.url

    def wait(self, timeout: float = 60) -> tuple[int, str]:
        out, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, err

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


@pytest.fixture(scope="module")
def browser():
    assert Path(CHROMIUM).exists(), "no chromium (make browser installs Debian's)"
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        yield b
        b.close()


def _mark(page, kind: str, points) -> None:
    """Click ``points`` on the frame the run asks ``kind`` to be marked on, once it is shown, and confirm."""
    page.wait_for_selector("#mark:not([hidden])")
    page.wait_for_function("""(kind) => { const s = window.spmConsole; return s.request && s.request.kind === kind && s.image
        && s.image.naturalWidth === 640 && document.getElementById('view').dataset.loaded.includes(s.request.frame); }""", arg=kind)
    for u, v in points:
        page.click("#view", position={"x": u, "y": v})
    page.click("#mark-confirm")


def _confirm_hand_over(page, subtask: str) -> None:
    page.wait_for_selector(f"#hand-over[data-subtask={subtask}]:not([hidden])")
    page.click("#hand-over-confirm")
    page.wait_for_selector(f"#st-{subtask}[data-status=succeeded]")


def _commands_between(evs: list[dict], first: str, second: str) -> tuple[int, dict, dict]:
    a = next(e for e in evs if e["type"] == first)
    b = next(e for e in evs if e["type"] == second and e["seq"] > a["seq"])
    return sum(1 for e in evs if e["type"] == "command" and a["seq"] < e["seq"] < b["seq"]), a, b


def test_console_marks_confirms_pauses_and_the_run_succeeds(browser, tmp_path):
    run = ConsoleRun(small_workflow(tmp_path), tmp_path / "run")
    try:
        page = browser.new_page()
        page.goto(run.url)
        page.wait_for_selector("#connection.ok")
        assert "you command this run" in page.inner_text("#role")

        # the token: nothing without it, nor with a wrong one; a second page is read-only
        base = run.url.split("?")[0]
        for url in (base, base + "?token=wrong", base + "live.jpg", base + "static/app.js"):
            with pytest.raises(urllib.error.HTTPError) as refused:
                urllib.request.urlopen(url, timeout=5)
            assert refused.value.code == 403
        from websockets.exceptions import InvalidStatus
        from websockets.sync.client import connect

        with pytest.raises(InvalidStatus) as ws_refused:
            connect(base.replace("http", "ws") + "ws", open_timeout=5)
        assert ws_refused.value.response.status_code == 403
        viewer = browser.new_page()
        viewer.goto(run.url)
        viewer.wait_for_selector("#connection.ok")
        assert "read-only" in viewer.inner_text("#role")

        # the hand-over, confirmed on the page (the read-only page cannot)
        page.wait_for_selector("#hand-over:not([hidden])")
        assert page.inner_text("#hand-over-name") == "Dock the arms"
        viewer.wait_for_selector("#hand-over:not([hidden])")
        viewer.click("#hand-over-confirm")
        viewer.wait_for_function("() => document.getElementById('answer').textContent.includes('read-only')")
        page.click("#hand-over-confirm")
        _confirm_hand_over(page, "identify_calot")
        _mark(page, "grasp_point", [GRASP])
        page.wait_for_selector("#st-retract_gallbladder[data-status=succeeded]")

        # the live image, the line clicked on it and confirmed
        _mark(page, "line", GOOD_LINE)
        page.wait_for_selector("#mark", state="hidden")
        viewer.click("#pause")
        viewer.wait_for_function("() => document.getElementById('answer').textContent.includes('refused: this page is read-only')")

        # pause as soon as an iteration is logged, check the page says so, resume
        page.wait_for_selector("#iterations tbody tr")
        page.click("#pause")
        page.wait_for_function("() => document.getElementById('paused-note').textContent.includes('PAUSED')")
        deadline = time.monotonic() + 10
        while not any(e["type"] == "paused" for e in events(run.out)):
            assert time.monotonic() < deadline, "the engine did not hold at a safe point"
            time.sleep(0.05)
        time.sleep(0.5)  # held: nothing moves
        page.click("#resume")
        _confirm_hand_over(page, "inspect_critical_view")
        page.wait_for_selector("#run-status[data-status]", timeout=60_000)
        assert page.get_attribute("#run-status", "data-status") == "succeeded", page.inner_text("#run-status")
        page.wait_for_selector("#connection.lost")  # the run is over: the page says its connection is gone
        assert "closed" in page.inner_text("#connection")
        assert page.get_attribute("#st-dissect_calot_triangle", "data-status") == "succeeded"
        assert page.locator("#iterations tbody tr").count() >= 1
        page.screenshot(path=str(tmp_path / "console.png"))
        code, err = run.wait()
    finally:
        run.kill()
    assert code == 0, err
    evs = events(run.out)
    grasp = next(e for e in evs if e["type"] == "operator_mark" and e["kind"] == "grasp_point")
    assert grasp["base_mm"] == pytest.approx([45, -15, -110], abs=3), "the clicked pixel, through stereo depth and the hand-eye, is the grasp point"
    to_grasp = next(e for e in evs if e["type"] == "command" and e.get("subtask") == "retract_gallbladder" and e["seq"] > grasp["seq"])
    assert to_grasp["seq"] > grasp["seq"] and not any(e["type"] == "command" and e.get("subtask") == "retract_gallbladder" and e["seq"] < grasp["seq"] for e in evs)
    mark = next(e for e in evs if e["type"] == "operator_mark" and e["kind"] == "line")
    clicked = [list(map(float, p)) for p in GOOD_LINE]  # a click lands within a pixel of where it was aimed
    assert mark["pixels"][0] == pytest.approx(clicked[0], abs=1) and mark["pixels"][1] == pytest.approx(clicked[1], abs=1)
    assert mark["who"] == "page-1" and mark["frame"].startswith("images/")
    assert (run.out / mark["frame"]).is_file()
    setup = next(e for e in evs if e["type"] == "perception_setup")
    assert setup["line"] == {"start_px": mark["pixels"][0], "end_px": mark["pixels"][1]}
    states = [e.get("state") for e in evs if e["type"] == "state" and e.get("subtask") == "dissect_calot_triangle"]
    assert "await_line" in states
    actions = [e["action"] for e in evs if e["type"] == "operator"]
    assert actions[:1] == ["confirm_hand_over"] and "mark" in actions and actions.index("pause") < actions.index("resume")
    moved, paused, resumed = _commands_between(evs, "paused", "resumed")
    assert moved == 0 and resumed["t_wall_s"] - paused["t_wall_s"] >= 0.45
    dock = next(e for e in evs if e["type"] == "subtask_end" and e["subtask"] == "dock_robot")
    assert dock["status"] == "succeeded" and "confirmed by the operator on the console" in dock["reason"]
    assert all(e["type"] != "operator" or e["who"] == "page-1" for e in evs), "a read-only page's command reached the run"


PACE = 10
"""The stop test's dry run runs ten times faster than real time (24 s of simulated time before the
first penetration: about 2.5 s of wall time), and pushes in at 0.15 mm/s: its 3 mm penetration
lasts 20 s simulated, 2 s on the wall, long enough for a page to see it and press stop."""


def test_console_refuses_a_bad_line_then_stop_mid_penetration_is_the_safe_stop(browser, tmp_path):
    run = ConsoleRun(small_workflow(tmp_path, real_time_factor=PACE, penetration_speed_mm_s=0.15), tmp_path / "run")
    try:
        page = browser.new_page()
        page.goto(run.url)
        for subtask in ("dock_robot", "identify_calot"):
            _confirm_hand_over(page, subtask)
        _mark(page, "grasp_point", [NO_DEPTH])
        page.wait_for_function("() => document.getElementById('mark-problem').textContent.includes('no valid stereo depth')")
        _mark(page, "grasp_point", [GRASP])
        _mark(page, "line", BAD_LINE)
        page.wait_for_function("() => document.getElementById('mark-problem').textContent.includes('refused')")
        assert "mark it again" in page.inner_text("#mark-problem")
        _mark(page, "line", GOOD_LINE)
        page.wait_for_function("() => document.getElementById('current').dataset.state === 'penetrate'", timeout=30_000)
        page.click("#stop")  # while psm1 pushes into the tissue
        page.wait_for_selector("#run-status[data-status]", timeout=60_000)
        assert page.get_attribute("#run-status", "data-status") == "aborted"
        page.wait_for_function("() => document.getElementById('faults').textContent.includes('held during penetrate')")
        assert "safe stop psm2: the run stopped because dissect_calot_triangle aborted" in page.inner_text("#faults")
        code, err = run.wait()
    finally:
        run.kill()
    assert code == 1, err
    evs = events(run.out)
    no_depth = next(e for e in evs if e["type"] == "operator_mark_refused" and e["kind"] == "grasp_point")
    assert "no valid stereo depth" in no_depth["reason"]
    refused = next(e for e in evs if e["type"] == "operator_mark_refused" and e["kind"] == "line")
    assert refused["pixels"][0] == pytest.approx(list(BAD_LINE[0]), abs=1) and "line.start_px" in refused["reason"]
    # the stop landed while the penetrate move was in progress: no measured at its target, then the safe stop
    penetrate = next(e for e in evs if e["type"] == "command" and e.get("step") == "penetrate")
    stop = next(e for e in evs if e["type"] == "operator" and e["action"] == "stop")
    interrupted = next(e for e in evs if e["type"] == "motion_interrupted")
    assert penetrate["seq"] < stop["seq"] < interrupted["seq"], "the stop did not land during the penetration"
    # short of the target, at most the 3 mm depth plus the measured pose's noise (a stop in the first
    # slice of the move finds psm1 still at its start: 3.03 mm off in one CI run)
    assert interrupted["arm"] == "psm1" and interrupted["step"] == "penetrate" and 0 < interrupted["to_target_mm"] < 3.0 + 0.2
    assert not any(e["type"] == "measured" and e.get("arm") == "psm1" and penetrate["seq"] < e["seq"] < interrupted["seq"] for e in evs)
    fault = next(e for e in evs if e["type"] == "fault" and e["seq"] > stop["seq"])
    assert fault["subtask"] == "dissect_calot_triangle" and "stopped by the operator" in fault["reason"]
    safe = {e["arm"]: e for e in reversed(evs) if e["type"] == "safe_stop" and e["seq"] > interrupted["seq"]}
    assert set(safe) == {"psm1", "psm2"} and not safe["psm1"].get("already_safe") and not safe["psm2"].get("already_safe"), "both arms are taken to safety"
    assert safe["psm1"]["reason"].startswith("stopped by the operator")
    moves = [e for e in evs if e["type"] == "command" and e.get("arm") == "psm1" and e["seq"] > safe["psm1"]["seq"]]
    assert [m["step"] for m in moves][-1:] == ["retreat"], "the dissector withdraws and retreats from where it was held"
    end = next(e for e in evs if e["type"] == "subtask_end" and e["subtask"] == "dissect_calot_triangle")
    assert end["status"] == "aborted" and "stopped by the operator" in end["reason"]
    summary = json.loads((run.out / "summary.json").read_text())
    assert summary["status"] == "aborted"
    assert next(s for s in summary["subtasks"] if s["id"] == "inspect_critical_view")["status"] == "skipped"


JUMP_MM = 20
"""The scene's jump between the first and the second frame of the dissection (captures 2 and 3: the
retraction's grasp frame is capture 1): 20 mm at 350 mm is 69 px, too far to track (25 px)."""
JUMPED_LINE = [(u + round(1200 * JUMP_MM / 350), v) for u, v in GOOD_LINE]


def test_console_re_marks_the_line_after_a_jump_too_large_to_track(browser, tmp_path):
    path = small_workflow(tmp_path)
    path.write_text(path.read_text().replace("      seed: 7\n", f"      seed: 7\n      motion: {{shift_mm: [{JUMP_MM}, 0, 0], from_capture: 3, until_capture: 3}}\n", 1))
    run = ConsoleRun(path, tmp_path / "run")
    try:
        page = browser.new_page()
        page.goto(run.url)
        for subtask in ("dock_robot", "identify_calot"):
            _confirm_hand_over(page, subtask)
        _mark(page, "grasp_point", [GRASP])
        _mark(page, "line", GOOD_LINE)
        page.wait_for_function("() => document.getElementById('mark-problem').textContent.includes('mark the line again')", timeout=30_000)
        assert "jumped" in page.inner_text("#mark-problem") and "track_max_jump_px 25" in page.inner_text("#mark-problem")
        assert "mark the line again" in page.inner_text("#faults")
        _mark(page, "line", JUMPED_LINE)
        page.wait_for_selector("#mark", state="hidden")
        _confirm_hand_over(page, "inspect_critical_view")
        page.wait_for_selector("#run-status[data-status]", timeout=60_000)
        assert page.get_attribute("#run-status", "data-status") == "succeeded", page.inner_text("#run-status")
        code, err = run.wait()
    finally:
        run.kill()
    assert code == 0, err
    evs = events(run.out)
    lost = next(e for e in evs if e["type"] == "line_lost")
    marks = [e for e in evs if e["type"] == "operator_mark" and e["kind"] == "line"]
    assert len(marks) == 2 and marks[0]["seq"] < lost["seq"] < marks[1]["seq"]
    assert marks[1]["pixels"][0] == pytest.approx(list(JUMPED_LINE[0]), abs=1) and marks[1]["frame"] != marks[0]["frame"]
    later = [e for e in evs if e["type"] == "perception" and e["seq"] > marks[1]["seq"]]
    assert later and later[0]["status"] == "ok" and later[0]["profile_px"][0][0] > JUMPED_LINE[0][0] - 5, "perception reads along the new mark"


def test_operator_marks_need_the_console_and_a_console_refuses_yes(tmp_path):
    workflow = small_workflow(tmp_path)
    without = run_spm("run", workflow, "--out", tmp_path / "a")
    assert without.code == 2
    assert "dissect_calot_triangle.params.line" in without.err and "--console" in without.err and str(workflow) in without.err
    assert not (tmp_path / "a").exists(), "nothing may run (not even the record) without the console"
    yes = run_spm("run", workflow, "--console", "--yes", "--out", tmp_path / "b")
    assert yes.code == 2 and "--console with --yes" in yes.err
    assert not (tmp_path / "b").exists()
    port = run_spm("run", workflow, "--console", "--port", "70000", "--out", tmp_path / "c")
    assert port.code == 2 and "--port" in port.err and "70000 is not a TCP port" in port.err
    host = run_spm("run", workflow, "--console", "--console-host", "203.0.113.7", "--out", tmp_path / "d")
    assert host.code == 2 and "--console: cannot listen on 203.0.113.7" in host.err and "Traceback" not in host.err
