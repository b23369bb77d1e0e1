"""``spm locate`` (a command registered by the blunt-dissection plugin through its entry point)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_spm

from spm.perception.calibration import StereoCalibration

DATA = Path(__file__).parent / "data"
HAMLYN = DATA / "hamlyn_heart_phantom"
KEYS = {"status", "reason", "confidence", "profile_px", "profile_mm", "groove_depth_mm", "target", "exposed"}
RANGE_KEYS = {"search_range_px", "search_range_source", "warnings"}
"""Added by the search-range work (tests/test_search_range.py); the fields above keep their names."""


def hamlyn_calib(tmp_path: Path) -> Path:
    load = lambda name: np.loadtxt(HAMLYN / name)
    T = load("calib.l2r.4x4")
    calib = StereoCalibration.from_arrays(
        (360, 288), load("calib.left.intrinsic.txt"), load("calib.left.distortion.txt"), load("calib.right.intrinsic.txt"), load("calib.right.distortion.txt"),
        T[:3, :3], T[:3, 3],
    )
    calib.save(tmp_path / "hamlyn.yaml")
    return tmp_path / "hamlyn.yaml"


def grooved_pair(tmp_path: Path, angle_deg: float = 20.0):
    """A rectified pair of a textured plane at 300 mm with a 4 mm deep groove through the centre."""
    h, w, f, b = 480, 640, 700.0, 50.0
    cx, cy = (w - 1) / 2, (h - 1) / 2
    rng = np.random.default_rng(1)
    tex = cv2.resize(rng.random((h // 3, (w + 200) // 3)).astype(np.float32), (w + 200, h), interpolation=cv2.INTER_CUBIC)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    a = np.radians(angle_deg)

    def disparity_at(x, y):
        dist = (x - cx) * -np.sin(a) + (y - cy) * np.cos(a)  # distance from the line through the centre, px
        return f * b / (300.0 + 4.0 * np.exp(-0.5 * (dist / 8.0) ** 2))

    crop = np.ascontiguousarray(tex[:, 100 : 100 + w])
    left = crop.astype(np.uint8)
    # right(x_r) = left(x_l) with x_l = x_r + d(x_l): solve for x_l by fixed-point iteration
    x_l = xs + disparity_at(xs, ys)
    for _ in range(5):
        x_l = xs + disparity_at(x_l, ys)
    right = cv2.remap(crop, x_l.astype(np.float32), ys, cv2.INTER_LINEAR)
    cv2.imwrite(str(tmp_path / "l.png"), left)
    cv2.imwrite(str(tmp_path / "r.png"), right.astype(np.uint8))
    half = 150
    start = (cx - half * np.cos(a), cy - half * np.sin(a))
    end = (cx + half * np.cos(a), cy + half * np.sin(a))
    return tmp_path / "l.png", tmp_path / "r.png", start, end, (f, b)


def test_locate_finds_the_groove_and_prints_one_json_object(tmp_path):
    left, right, start, end, (f, b) = grooved_pair(tmp_path)
    params = tmp_path / "params.yaml"  # 300 mm at f 700 px, B 50 mm: disparities about 116 px
    params.write_text("stereo:\n  disparity: {min_disparity: 80, num_disparities: 64}\n")
    res = run_spm(
        "locate", left, right, "--start", f"{start[0]:.1f},{start[1]:.1f}", "--end", f"{end[0]:.1f},{end[1]:.1f}", "--focal-px", f, "--baseline-mm", b,
        "--params", params, "--json", "--preview", tmp_path / "p.png",
    )
    assert res.code == 0, res.out + res.err
    doc = json.loads(res.out)
    assert set(doc) == KEYS | RANGE_KEYS and doc["status"] == "ok" and doc["reason"] is None
    profile = np.array(doc["profile_px"])
    # every profile point on the true groove line within 2 px (the line passes through the centre)
    a = np.radians(20.0)
    dist = (profile[:, 0] - 319.5) * -np.sin(a) + (profile[:, 1] - 239.5) * np.cos(a)
    assert np.median(np.abs(dist)) < 1.0 and np.percentile(np.abs(dist), 95) < 2.0
    depth = np.array([d for d in doc["groove_depth_mm"] if d is not None])
    assert 2.5 < np.median(depth) < 4.5  # true 4 mm; SGBM rounds the bottom
    z = np.array(doc["target"]["mm"])[2]
    assert 300 < z < 306
    assert doc["exposed"] is False
    assert cv2.imread(str(tmp_path / "p.png")).shape == (480, 640, 3)


def test_locate_on_the_real_heart_phantom_gives_a_profile_or_a_reasoned_refusal(tmp_path):
    calib = hamlyn_calib(tmp_path)
    params = tmp_path / "p.yaml"
    params.write_text("stereo: {disparity: {num_disparities: 32}}\n")
    res = run_spm("locate", HAMLYN / "f7_dynamic_deint_L_0100.png", HAMLYN / "f7_dynamic_deint_R_0100.png", "--start", "120,150", "--end", "250,150", "--calib", calib, "--params", params, "--json")
    assert res.code in (0, 1), res.err
    doc = json.loads(res.out)
    assert set(doc) == KEYS | RANGE_KEYS
    if doc["status"] == "refused":
        assert res.code == 1 and doc["reason"] and doc["target"] is None
    else:
        assert res.code == 0 and doc["target"] is not None and len(doc["profile_px"]) > 10


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--start", "10,10", "--end", "900,10", "--focal-px", "500", "--baseline-mm", "5"], "outside the 360x288 image"),
        (["--start", "10,10", "--end", "10,10", "--focal-px", "500", "--baseline-mm", "5"], "same point"),
        (["--start", "10,10", "--end", "50,10"], "give --focal-px and --baseline-mm"),
        (["--start", "10;10", "--end", "50,10", "--focal-px", "500", "--baseline-mm", "5"], "expected U,V"),
        (["--start", "10,10", "--end", "50,10", "--focal-px", "500", "--baseline-mm", "5", "--params", "{BADPARAMS}"], "profile.group_size"),
        (["--start", "10,10", "--end", "50,10", "--calib", "{MISSING}"], "none.yaml: no such file"),
    ],
)
def test_locate_bad_input_exits_2(tmp_path, extra, words):
    (tmp_path / "bad.yaml").write_text("profile: {group_size: many}\n")
    subst = {"{BADPARAMS}": str(tmp_path / "bad.yaml"), "{MISSING}": str(tmp_path / "none.yaml")}
    res = run_spm("locate", HAMLYN / "f7_dynamic_deint_L_0100.png", HAMLYN / "f7_dynamic_deint_R_0100.png", *[subst.get(a, a) for a in extra])
    assert res.code == 2, res.out + res.err
    assert words in res.err and "Traceback" not in res.err


def test_locate_mismatched_pair_and_missing_file(tmp_path):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((50, 60, 3), np.uint8))
    res = run_spm("locate", HAMLYN / "f7_dynamic_deint_L_0100.png", small, "--start", "1,1", "--end", "5,5", "--focal-px", "500", "--baseline-mm", "5")
    assert res.code == 2 and "not a stereo pair" in res.err
    res = run_spm("locate", tmp_path / "nope.png", small, "--start", "1,1", "--end", "5,5", "--focal-px", "500", "--baseline-mm", "5")
    assert res.code == 2 and "no such file" in res.err


def test_commands_hook_adds_locate_to_spm_and_rejects_builtin_names(tmp_path):
    """``spm_register_commands``: locate comes from the plugin; a plugin may not shadow a built-in."""
    res = run_spm("--help")
    assert "locate" in res.out
    info = tmp_path / "spm_shadow-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: spm-shadow\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[spm]\nshadow = spm_shadow_mod\n")
    (tmp_path / "spm_shadow_mod.py").write_text(
        "from spm.hookspecs import hookimpl\n"
        "from spm.cli.command import Command\n"
        "class Run(Command):\n"
        "    name = 'run'\n"
        "    summary = 'shadows the built-in run'\n"
        "    def add_arguments(self, p): pass\n"
        "    def run(self, args): return 0\n"
        "@hookimpl\n"
        "def spm_register_commands(register):\n"
        "    register(Run())\n"
    )
    res = run_spm("plugins", env={"PYTHONPATH": str(tmp_path)})
    assert res.code == 2 and "registers command 'run', a built-in command" in res.err


def test_locate_on_a_rendered_phantom_is_within_the_benchmarked_accuracy(tmp_path):
    """bench/accuracy.py measures 0.16-0.22 mm in-plane (about 0.6-0.8 px) on tissue at 350 mm."""
    from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, render

    rig = StereoRigParams()
    fr = render(Phantom(PhantomParams(texture="tissue", rotation_deg=40, seed=5)), rig)
    cv2.imwrite(str(tmp_path / "l.png"), fr.left)
    cv2.imwrite(str(tmp_path / "r.png"), fr.right)
    (tmp_path / "p.yaml").write_text("stereo:\n  disparity: {min_disparity: 144, num_disparities: 48}\n")
    s, e = fr.line_px[0], fr.line_px[-1]
    res = run_spm("locate", tmp_path / "l.png", tmp_path / "r.png", "--start", f"{s[0] + 2:.1f},{s[1] - 2:.1f}", "--end", f"{e[0] - 2:.1f},{e[1] + 2:.1f}",
                  "--focal-px", rig.focal_px, "--baseline-mm", rig.baseline_mm, "--params", tmp_path / "p.yaml", "--json")
    assert res.code == 0, res.out + res.err
    doc = json.loads(res.out)
    profile = np.array(doc["profile_px"])
    dist = np.min(np.linalg.norm(profile[:, None, :] - fr.line_px[None, :, :], axis=2), axis=1)
    assert np.median(dist) < 1.0
    target = np.array(doc["target"]["mm"])
    assert np.min(np.linalg.norm(fr.line_mm - target, axis=1)) < 2.0
