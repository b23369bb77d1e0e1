"""Hostile input to the perception, calibration and report commands (issue 15): each is exit 2
with one message naming the argument or file and the problem, never exit 3 "internal error";
what can be read (a CSV as spreadsheets write it, a record with an odd field) is read.

Everything runs the real ``spm`` in a subprocess on real files (the OpenCV checkerboard pairs,
calibration YAMLs written by :class:`StereoCalibration`, CSVs in each encoding)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import run_spm

from spm.perception.calibration import StereoCalibration

BOARD_DIR = Path(__file__).parent / "data" / "chessboard_stereo_opencv"
LEFT, RIGHT = BOARD_DIR / "left01.jpg", BOARD_DIR / "right01.jpg"
"""A 640 x 480 pair: the perception commands read it before they refuse a flag."""
RIG = ["--focal-px", "500", "--baseline-mm", "5"]
LINE = ["--start", "100,100", "--end", "300,300"]


def refused(res, *words: str) -> None:
    """Exit 2, one ``error:`` line naming every one of ``words``, no traceback, no internal error."""
    assert res.code == 2, f"exit {res.code}\n{res.out}\n{res.err}"
    assert "Traceback" not in res.err and "internal error" not in res.err, res.err
    errors = [line for line in res.err.splitlines() if "error: " in line]
    assert len(errors) == 1, res.err
    for w in words:
        assert w in errors[0], f"{w!r} not in {errors[0]!r}"


def calib_yaml(tmp_path: Path, name: str, **change) -> Path:
    """A calibration file of a 640 x 480 rectified rig (f 500 px, B 50 mm) with ``change`` applied
    (``left_K`` for the left camera matrix, else a top-level field)."""
    doc = StereoCalibration.rectified_pinhole((640, 480), 500.0, 50.0).model_dump(exclude_none=True)
    for key, value in change.items():
        if key == "left_K":
            doc["left"]["K"] = value
        else:
            doc[key] = value
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


# ------------------------------------------------------------------------------- spm locate
@pytest.mark.parametrize(
    "flags, words",
    [
        (["--focal-px", "nan", "--baseline-mm", "5"], ["argument --focal-px", "'nan' is not a finite number"]),
        (["--focal-px", "inf", "--baseline-mm", "5"], ["argument --focal-px", "'inf' is not a finite number"]),
        (["--focal-px", "500", "--baseline-mm=-inf"], ["argument --baseline-mm", "'-inf' is not a finite number"]),
        ([*RIG, "--cx", "nan"], ["argument --cx", "'nan' is not a finite number"]),
        ([*RIG, "--cy", "inf"], ["argument --cy", "'inf' is not a finite number"]),
        (["--focal-px", "1e-300", "--baseline-mm", "5"], ["--focal-px", "field of view of 180 deg"]),
        (["--focal-px", "500", "--baseline-mm", "1e300"], ["--baseline-mm", "1e+300 mm is outside a stereo rig's plausible range"]),
        ([*RIG, "--cx", "1e300"], ["--cx/--cy", "outside the 640x480 image"]),
        ([*RIG, "--preview", "{T}/p.xyz"], ["argument --preview", "p.xyz", "suffix '.xyz' is not an image format OpenCV can write"]),
        ([*RIG, "--preview", "{T}"], ["argument --preview", "is a folder"]),
        ([*RIG, "--preview", "{T}/missing/p.png"], ["argument --preview", "no folder", "missing"]),
        ([*RIG, "--params", "{T}/binary.yaml"], ["--params", "binary.yaml", "not a YAML text file (not UTF-8"]),
        ([*RIG, "--params", "{T}"], ["argument --params", "is a folder, not a file"]),
        ([*RIG, "--params", "{T}/huge_range.yaml"], ["--params stereo.disparity.num_disparities 1048576", "wider than the 640 px image"]),
        (["--start", "nan,100", "--end", "300,300", *RIG], ["argument --start", "'nan' is not a finite number"]),
    ],
)
def test_locate_refuses_bad_flags(tmp_path, flags, words):
    (tmp_path / "binary.yaml").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "huge_range.yaml").write_text("stereo: {disparity: {num_disparities: 1048576}}\n")
    line = [] if "--start" in flags else LINE
    res = run_spm("locate", LEFT, RIGHT, *line, *[f.replace("{T}", str(tmp_path)) for f in flags])
    refused(res, *words)


SINGULAR = [
    ({"left_K": [[0, 0, 0], [0, 0, 0], [0, 0, 1]]}, "left: K: the focal lengths fx 0 and fy 0 px must be positive (a singular camera matrix)"),
    ({"R": [[0, 0, 0], [0, 0, 0], [0, 0, 0]]}, "R: not a rotation"),
    ({"R": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "R: a reflection, not a rotation"),
    ({"T_mm": [0, 0, 0]}, "T_mm: the baseline (|T_mm|) 0 mm is outside a stereo rig's plausible range"),
    ({"image_size": [100000000, 100000000]}, "image_size 100000000x100000000 px: each side must be in [16, 8192] px"),
]


@pytest.mark.parametrize("change, words", SINGULAR, ids=["K", "R", "reflection", "T", "size"])
def test_locate_refuses_a_singular_calibration(tmp_path, change, words):
    calib = calib_yaml(tmp_path, "singular.yaml", **change)
    res = run_spm("locate", LEFT, RIGHT, *LINE, "--calib", calib)
    refused(res, f"--calib {calib}", words)


# ------------------------------------------------------------------------------- spm disparity
@pytest.mark.parametrize(
    "flags, words",
    [
        (["--num-disparities", "1048576"], ["--num-disparities 1048576", "wider than the 640 px image (at most 640 px"]),
        (["--min-disparity", "100000"], ["--min-disparity 100000", "beyond the 640 px image width"]),
        (["--focal-px", "nan", "--baseline-mm", "5"], ["argument --focal-px", "'nan' is not a finite number"]),
        (["--preview", "{T}/p.xyz"], ["argument --preview", "'.xyz' is not an image format OpenCV can write"]),
        (["--calib", "{T}/none.yaml"], ["argument --calib", "none.yaml: no such file"]),
        (["--calib", "{T}/binary.yaml"], ["--calib", "binary.yaml: not a YAML text file (not UTF-8"]),
    ],
)
def test_disparity_refuses_bad_flags(tmp_path, flags, words):
    (tmp_path / "binary.yaml").write_bytes(bytes(range(128, 256)))
    res = run_spm("disparity", LEFT, RIGHT, "-o", tmp_path / "d.npy", *[f.replace("{T}", str(tmp_path)) for f in flags])
    refused(res, *words)
    assert not (tmp_path / "d.npy").exists()


@pytest.mark.parametrize("change, words", SINGULAR[:2], ids=["K", "R"])
def test_disparity_refuses_a_singular_calibration(tmp_path, change, words):
    """Before the fix a singular K or R gave exit 0 and a disparity map of zeros."""
    calib = calib_yaml(tmp_path, "singular.yaml", **change)
    res = run_spm("disparity", LEFT, RIGHT, "-o", tmp_path / "d.npy", "--calib", calib, "--num-disparities", "64")
    refused(res, f"--calib {calib}", words)
    assert not (tmp_path / "d.npy").exists()


@pytest.mark.parametrize("out, words", [("{T}/missing/d.npy", ["argument -o/--out", "no folder", "missing"]), ("{T}", ["argument -o/--out", "is a folder"])])
def test_disparity_output_into_a_missing_folder_or_onto_a_folder(tmp_path, out, words):
    res = run_spm("disparity", LEFT, RIGHT, "-o", out.replace("{T}", str(tmp_path)))
    refused(res, *words)


def test_a_calibration_the_rectifier_reads_is_still_accepted(tmp_path):
    """The validation refuses nothing sound: the rectified rig of :func:`calib_yaml` unchanged."""
    res = run_spm("disparity", LEFT, RIGHT, "-o", tmp_path / "d.npy", "--calib", calib_yaml(tmp_path, "ok.yaml"), "--num-disparities", "64", "--json")
    assert res.code == 0, res.err
    assert np.load(tmp_path / "d.npy").shape == (480, 640)


# ------------------------------------------------------------------------------- spm calibrate stereo
def stereo(tmp_path: Path, flags: dict[str, str] | None = None, left: str = f"{BOARD_DIR}/left*.jpg", right: str = f"{BOARD_DIR}/right*.jpg"):
    """``spm calibrate stereo`` of the OpenCV pairs (9x6 corners, 25 mm squares, -o calib.yaml)
    with ``flags`` added or replacing those."""
    args = {"--left": left, "--right": right, "--board": "9x6", "--square-mm": "25", "-o": str(tmp_path / "calib.yaml"), **(flags or {})}
    return run_spm("calibrate", "stereo", *[x for kv in args.items() for x in kv])


@pytest.mark.parametrize(
    "flag, value, words",
    [
        ("--board", "99999999999x6", ["argument --board", "'99999999999x6'", "each 2 to 100"]),
        ("--board", "1x6", ["argument --board", "each 2 to 100"]),
        ("--square-mm", "inf", ["argument --square-mm", "'inf' is not a finite number"]),
        ("--square-mm", "1e-300", ["argument --square-mm", "'1e-300' must be in [0.1, 1000] mm"]),
        ("-o", "{T}/missing/calib.yaml", ["argument -o/--out", "no folder", "missing"]),
        ("-o", "{T}", ["argument -o/--out", "is a folder"]),
        ("--preview", "{T}/a_file", ["argument --preview", "a_file: is a file, not a folder"]),
    ],
)
def test_calibrate_stereo_refuses_bad_flags(tmp_path, flag, value, words):
    (tmp_path / "a_file").write_text("x")
    refused(stereo(tmp_path, {flag: value.replace("{T}", str(tmp_path))}), *words)


def test_the_left_images_given_as_the_right_ones_are_refused(tmp_path):
    res = stereo(tmp_path, right=f"{BOARD_DIR}/left*.jpg")
    refused(res, "--left", "--right", "match the same 13 files")
    assert not (tmp_path / "calib.yaml").exists()


def test_copies_of_the_left_images_as_the_right_ones_are_a_degenerate_calibration(tmp_path):
    """Before the fix: exit 0 and a calibration with a 0.00 mm baseline."""
    for i in ("01", "02", "03", "04"):
        shutil.copy(BOARD_DIR / f"left{i}.jpg", tmp_path / f"L{i}.jpg")
        shutil.copy(BOARD_DIR / f"left{i}.jpg", tmp_path / f"R{i}.jpg")
    res = stereo(tmp_path, left=f"{tmp_path}/L*.jpg", right=f"{tmp_path}/R*.jpg")
    refused(res, "degenerate calibration, not written", "the baseline came out at 0.00 mm", "disparity of 0.00 px", "left images given as the right ones")
    assert not (tmp_path / "calib.yaml").exists()


@pytest.mark.parametrize(
    "flags, words",
    [
        (["--poses", "99999999999"], ["argument --poses", "'99999999999': expected a whole number in [3, 1000] poses"]),
        (["--poses", "12", "--speed-mm-s", "inf"], ["argument --speed-mm-s", "'inf' is not a finite number"]),
        (["--poses", "12", "--depth-mm", "nan,400"], ["argument --depth-mm", "'nan,400': expected NEAR,FAR in mm"]),
        (["--poses", "12", "--record", "{T}/a_file"], ["argument --record", "is a file, not a folder"]),
        (["--poses", "12", "-o", "{T}/missing/p.csv"], ["argument -o/--out", "no folder"]),
    ],
)
def test_collect_hand_eye_refuses_bad_flags(tmp_path, flags, words):
    """Before the fix ``--poses 99999999999`` was a MemoryError (146 TiB of candidate poses)."""
    (tmp_path / "a_file").write_text("x")
    out = [] if "-o" in flags else ["-o", str(tmp_path / "p.csv")]
    res = run_spm("calibrate", "collect-hand-eye", "workflows/cholecystectomy.yaml", "--arm", "psm1", *out, *[f.replace("{T}", str(tmp_path)) for f in flags])
    refused(res, *words)


def test_a_wrong_square_size_is_an_implausible_baseline(tmp_path):
    """The baseline scales with the square size: 1000 mm squares (the board's are about 25 mm)
    make a rig of metres, refused with the hint."""
    res = stereo(tmp_path, {"--square-mm": "1000"}, left=f"{BOARD_DIR}/left0[1-3].jpg", right=f"{BOARD_DIR}/right0[1-3].jpg")
    refused(res, "degenerate calibration, not written", "outside a stereo rig's plausible range", "is 1000 mm the board's?")
    assert not (tmp_path / "calib.yaml").exists()


# ------------------------------------------------------------------------------- spm calibrate hand-eye
HEADER = "camera_x_mm,camera_y_mm,camera_z_mm,robot_x_mm,robot_y_mm,robot_z_mm"
T_MM = np.array([10.0, 20.0, 30.0])


def pair_rows(n: int = 10) -> list[str]:
    """``n`` CSV rows of points related by a pure translation :data:`T_MM`."""
    cam = np.random.default_rng(0).uniform([-150, -100, 250], [150, 100, 450], (n, 3))
    return [",".join(f"{v:.4f}" for v in (*c, *(c + T_MM))) for c in cam]


def hand_eye(tmp_path: Path, pairs: Path, out: Path | None = None):
    return run_spm("calibrate", "hand-eye", "--pairs", pairs, "-o", out or tmp_path / "handeye.yaml")


@pytest.mark.parametrize(
    "encoding, text",
    [
        ("utf-8-sig", "\n".join([HEADER, *pair_rows()])),  # a spreadsheet's "CSV UTF-8"
        ("latin-1", "\n".join([HEADER + ",note", *(r + ",café" for r in pair_rows())])),
        ("utf-16", "\n".join([HEADER.replace(",", "\t"), *(r.replace(",", "\t") for r in pair_rows())])),  # "Unicode text"
        ("utf-8", "\n".join([HEADER.replace(",", ";"), *(r.replace(",", ";") for r in pair_rows())])),
    ],
    ids=["utf-8-bom", "latin-1", "utf-16-tabs", "semicolons"],
)
def test_hand_eye_reads_csvs_as_spreadsheets_write_them(tmp_path, encoding, text):
    """Before the fix: a byte-order mark gave "missing column camera_x_mm" under a header that looks
    right, Latin-1 and UTF-16 an internal error."""
    pairs = tmp_path / "pairs.csv"
    pairs.write_bytes((text + "\n").encode(encoding))
    res = hand_eye(tmp_path, pairs)
    assert res.code == 0, res.err
    doc = yaml.safe_load((tmp_path / "handeye.yaml").read_text())
    assert np.allclose(doc["t_mm"], T_MM, atol=1e-3) and np.allclose(doc["R"], np.eye(3), atol=1e-6) and doc["n_points"] == 10


@pytest.mark.parametrize(
    "row, words",
    [
        ("nan,1,2,3,4,5", ["pairs.csv:5: camera_x_mm is nan: every value must be a finite number"]),
        ("1,2,3,4,5,-inf", ["pairs.csv:5: robot_z_mm is -inf: every value must be a finite number"]),
        ("1,2,3,4,5,1e300", ["pairs.csv:5: robot_z_mm 1e300 is 1e+300 mm from the origin"]),
        ("1,2,x,4,5,6", ["pairs.csv:5: camera_z_mm 'x' is not a number"]),
        ("1,2,3", ["pairs.csv:5: no value for robot_x_mm (the row has 3 fields)"]),
    ],
    ids=["nan", "inf", "huge", "text", "short"],
)
def test_hand_eye_refuses_a_bad_value_at_its_line_and_column(tmp_path, row, words):
    rows = pair_rows()
    rows[3] = row
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("\n".join([HEADER, *rows]) + "\n")
    refused(hand_eye(tmp_path, pairs), "--pairs", *words)
    assert not (tmp_path / "handeye.yaml").exists()


def test_hand_eye_refuses_binary_data(tmp_path):
    pairs = tmp_path / "pairs.csv"
    pairs.write_bytes(HEADER.encode() + b"\n" + bytes(range(32)) + b"\n")
    refused(hand_eye(tmp_path, pairs), "--pairs", "pairs.csv:2: not a text CSV (control character 0x00")


@pytest.mark.parametrize("out, words", [("{T}/missing/he.yaml", ["argument -o/--out", "no folder", "missing"]), ("{T}", ["argument -o/--out", "is a folder"])])
def test_hand_eye_output_into_a_missing_folder_or_onto_a_folder(tmp_path, out, words):
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("\n".join([HEADER, *pair_rows()]) + "\n")
    refused(hand_eye(tmp_path, pairs, Path(out.replace("{T}", str(tmp_path)))), *words)


def test_hand_eye_pairs_that_are_a_folder(tmp_path):
    refused(hand_eye(tmp_path, tmp_path), "argument --pairs", "is a folder, not a file")


# ------------------------------------------------------------------------------- spm report
def record(tmp_path: Path, events: list[dict], summary: dict | None = None) -> Path:
    """A run record folder of ``events`` (one JSON object a line, as the recorder writes them)."""
    folder = tmp_path / "rec"
    folder.mkdir()
    (folder / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    if summary is not None:
        (folder / "summary.json").write_text(json.dumps(summary))
    return folder


def plain_run(**subtask_end) -> list[dict]:
    """A run of one subtask ``a`` through two states, ``subtask_end`` fields replaced."""
    t = {"t_sim_s": 0.0, "t_wall_s": 0.0}
    return [
        {"seq": 1, "type": "run_start", **t, "procedure": "p", "phases": [{"id": "ph", "subtasks": [{"id": "a", "type": "x"}]}]},
        {"seq": 2, "type": "state", **t, "subtask": "a", "source": "IDLE", "trigger": "start", "state": "RUNNING"},
        {"seq": 3, "type": "state", **t, "subtask": "a", "source": "RUNNING", "trigger": "done", "state": "SUCCEEDED"},
        {"seq": 4, "type": "subtask_end", "t_sim_s": 1.0, "t_wall_s": 1.0, "subtask": "a", "status": "succeeded", "iterations": 1, "duration_s": 1.0, **subtask_end},
        {"seq": 5, "type": "run_end", "t_sim_s": 1.0, "t_wall_s": 1.0, "status": "succeeded"},
    ]


@pytest.mark.parametrize(
    "events, summary, words",
    [
        ([{**e, "seq": "x"} if e["seq"] == 3 else e for e in plain_run()], None, "events.jsonl:3: seq is \"x\", not a whole number"),
        (plain_run(duration_s=float("nan")), None, "events.jsonl:4: duration_s is NaN, not a finite number"),
        (plain_run(iterations=float("inf")), None, "events.jsonl:4: iterations is Infinity, not a whole number"),
        ([{**e, "t_sim_s": float("nan")} for e in plain_run()], None, "events.jsonl:1: t_sim_s is NaN, not a finite number (and 4 more)"),
        (plain_run(), {"status": "succeeded", "subtasks": [{"id": "a", "status": "succeeded", "duration_s": float("nan"), "iterations": float("nan")}]},
         "summary.json: subtasks[0].duration_s is NaN, not a finite number"),
    ],
    ids=["seq", "duration", "iterations", "t_sim", "summary"],
)
def test_report_on_a_record_with_odd_numbers_is_built_with_a_warning(tmp_path, events, summary, words):
    """Before the fix: exit 3. The report is still built (as for a cut line), and the warning names
    the file, the line (or the place in the summary) and the field."""
    folder = record(tmp_path, events, summary)
    res = run_spm("report", folder)
    assert res.code == 0, res.err
    assert "Traceback" not in res.err and "internal error" not in res.err
    assert any(words in line and "spm: warning:" in line and "the page treats it as missing" in line for line in res.err.splitlines()), res.err
    html = (folder / "report.html").read_text()
    assert "succeeded" in html and words.split(":")[-1].strip() in html.replace("&quot;", '"')


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -1, 1e30, "x"], ids=["nan", "inf", "negative", "huge", "text"])
def test_report_on_iteration_events_whose_iteration_is_no_index(tmp_path, value):
    """The iteration table and the per-iteration plot number rows by ``iteration``: one that is not
    an index is shown as written and numbers nothing (before: ValueError, OverflowError, ZeroDivisionError)."""
    events = plain_run()
    t = {"t_sim_s": 0.5, "t_wall_s": 0.5, "subtask": "a"}
    events[3:3] = [{"seq": 10 + i, "type": "iteration", **t, "iteration": it, "depth_mm": 1.0 + i} for i, it in enumerate([0, value, 2])]
    folder = record(tmp_path, events)
    res = run_spm("report", folder)
    assert res.code == 0, res.err
    assert (folder / "report.html").is_file() and "internal error" not in res.err
