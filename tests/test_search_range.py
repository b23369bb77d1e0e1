"""The stereo search range follows the rig: ``--depth-range-mm``, the coarse pass, explicit flags,
the pile-up warning and ``spm locate``'s refusal naming the range (real OpenCV, real images)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import ROOT, Result, run_spm

from spm.cli.main import main
from spm.perception.disparity import SearchRange, check_search_range, coarse_search_range, compute_disparity, disparity_range
from spm.perception.params import DisparityParams

DOCS = ROOT / "docs"
README_PAIR = (DOCS / "example_left.png", DOCS / "example_right.png")
README_RIG = ("--focal-px", "1200", "--baseline-mm", "50")
"""docs/example_*.png: the phantom at 350 mm, f 1200 px, B 50 mm: d = 171 px."""
README_LINE = ("--start", "222,202", "--end", "414,272")
FIX_WORDS = "--depth-range-mm NEAR,FAR"


@pytest.fixture(scope="module")
def near_pair(tmp_path_factory) -> tuple[Path, Path, np.ndarray, np.ndarray]:
    """A rendered phantom at 350 mm with f 650 px, B 50 mm (d = 93 px): left, right, line ends."""
    from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, render

    fr = render(Phantom(PhantomParams(texture="tissue", rotation_deg=20, seed=4)), StereoRigParams(focal_px=650))
    folder = tmp_path_factory.mktemp("d93")
    cv2.imwrite(str(folder / "l.png"), fr.left)
    cv2.imwrite(str(folder / "r.png"), fr.right)
    return folder / "l.png", folder / "r.png", fr.line_px[0], fr.line_px[-1]


def spm(capsys, *args) -> Result:
    """``spm ARGS`` in this process (a subprocess costs about 1.5 s of imports); exit code and output."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse's usage errors
        code = exc.code
    captured = capsys.readouterr()
    return Result(code, captured.out, captured.err)


def disparity_json(capsys, tmp_path: Path, left: Path, right: Path, *extra: str):
    res = spm(capsys, "disparity", left, right, "-o", tmp_path / "d.npy", "--json", *extra)
    assert res.code == 0, res.err
    return res.json(), res.err


def test_depth_range_sets_the_search_range_and_the_map_is_right(capsys, tmp_path):
    doc, err = disparity_json(capsys, tmp_path, *README_PAIR, "--depth-range-mm", "300,400", *README_RIG)
    assert doc["search_range_px"] == list(disparity_range(1200, 50, 300, 400)) == [148, 64]
    assert doc["search_range_source"] == "depth_range"
    assert abs(doc["disparity_px"]["median"] - 171.4) < 1.0
    assert doc["warnings"] == [] and "warning" not in err


@pytest.mark.parametrize("pair, true_px", [("readme", 171.4), ("near", 92.9)])
def test_coarse_pass_finds_a_range_holding_the_true_disparity(near_pair, pair, true_px):
    left, right = (cv2.imread(str(p)) for p in (README_PAIR if pair == "readme" else near_pair[:2]))
    coarse = coarse_search_range(left, right)
    found = coarse.search_range
    assert found is not None and found.source == "coarse_pass"
    assert found.min_disparity + 4 <= true_px <= found.stop - 5
    assert found.num_disparities <= 64  # tight: the full match costs in proportion to the range
    full = compute_disparity(left, right, found.applied_to(DisparityParams()))
    assert abs(np.nanmedian(full.disparity) - true_px) < 1.0


def test_disparity_without_a_rig_uses_the_coarse_pass(capsys, tmp_path):
    doc, err = disparity_json(capsys, tmp_path, *README_PAIR)
    assert doc["search_range_source"] == "coarse_pass" and "coarse_pass_ms" in doc["timings_ms"]
    lo, num = doc["search_range_px"]
    assert lo < 171 < lo + num and abs(doc["disparity_px"]["median"] - 171.4) < 1.0
    assert doc["warnings"] == [] and err == ""


def test_explicit_flags_win_over_the_depth_range(capsys, tmp_path):
    doc, _ = disparity_json(capsys, tmp_path, *README_PAIR, "--depth-range-mm", "300,400", *README_RIG, "--min-disparity", "160", "--num-disparities", "32")
    assert doc["search_range_px"] == [160, 32] and doc["search_range_source"] == "explicit"


def test_pile_up_warning_fires_on_the_readme_pair_with_the_old_default_range(capsys, tmp_path):
    doc, err = disparity_json(capsys, tmp_path, *README_PAIR, "--num-disparities", "64")
    assert doc["search_range_px"] == [0, 64] and doc["search_range_source"] == "explicit"
    assert len(doc["warnings"]) == 1 and "[0, 64) px" in doc["warnings"][0] and FIX_WORDS in doc["warnings"][0]
    assert err.startswith("warning: ") and "lie at the ends of the search range [0, 64) px" in err


def test_range_check_tells_a_range_that_misses_from_one_that_fits():
    left, right = (cv2.imread(str(p)) for p in README_PAIR)
    for (lo, num), wrong in (((0, 64), True), ((176, 64), True), ((148, 64), False), ((128, 112), False)):
        rng = SearchRange(lo, num, "explicit")
        check = check_search_range(compute_disparity(left, right, rng.applied_to(DisparityParams())).disparity, rng)
        assert check.suspicious == wrong, (rng.label(), check)
        assert (check.warning() is not None) == wrong


def test_locate_finds_the_d93_target_without_range_flags(capsys, near_pair):
    left, right, s, e = near_pair
    res = spm(capsys, "locate", left, right, "--start", f"{s[0] + 2:.1f},{s[1] - 2:.1f}", "--end", f"{e[0] - 2:.1f},{e[1] + 2:.1f}", "--focal-px", "650", "--baseline-mm", "50", "--json")
    assert res.code == 0, res.out + res.err
    doc = res.json()
    assert doc["status"] == "ok" and doc["search_range_source"] == "coarse_pass" and doc["warnings"] == []
    lo, num = doc["search_range_px"]
    assert lo < 93 < lo + num
    assert abs(doc["target"]["mm"][2] - 350) < 5


def test_locate_refusal_names_the_search_range_when_it_is_wrong():
    res = run_spm("locate", *README_PAIR, *README_LINE, *README_RIG, "--min-disparity", "0", "--num-disparities", "64", "--json")
    assert res.code == 1, res.out + res.err
    doc = res.json()
    assert doc["status"] == "refused" and doc["search_range_px"] == [0, 64]
    assert "search range [0, 64) px is the likely cause" in doc["reason"] and FIX_WORDS in doc["reason"]
    assert doc["warnings"] and "warning:" in res.err


def test_locate_parameter_file_range_wins_over_the_coarse_pass(capsys):
    res = spm(capsys, "locate", *README_PAIR, *README_LINE, *README_RIG, "--params", DOCS / "example_params.yaml", "--json")
    assert res.code == 0, res.out + res.err
    doc = res.json()
    assert doc["search_range_px"] == [128, 112] and doc["search_range_source"] == "explicit"
    assert doc["warnings"] == []


@pytest.mark.parametrize("value, words", [("300", "expected NEAR,FAR"), ("500,300", "need 0 < NEAR < FAR"), ("-1,5", "need 0 < NEAR < FAR"), ("abc", "expected NEAR,FAR")])
def test_bad_depth_range_is_a_usage_error_naming_the_flag(capsys, value, words):
    res = spm(capsys, "locate", *README_PAIR, *README_LINE, *README_RIG, f"--depth-range-mm={value}")
    assert res.code == 2, res.out + res.err
    assert "--depth-range-mm" in res.err and words in res.err and "Traceback" not in res.err


def test_bad_depth_range_exits_2_from_the_real_command_line():
    res = run_spm("disparity", *README_PAIR, "-o", "/dev/null", "--depth-range-mm", "500,300", *README_RIG)
    assert res.code == 2 and "argument --depth-range-mm: need 0 < NEAR < FAR" in res.err and "Traceback" not in res.err


def test_depth_range_beyond_the_image_is_a_usage_error(capsys, tmp_path):
    res = spm(capsys, "disparity", *README_PAIR, "-o", tmp_path / "d.npy", "--depth-range-mm", "10,50", *README_RIG)
    assert res.code == 2 and "--depth-range-mm 10,50" in res.err and "image width" in res.err and "Traceback" not in res.err
