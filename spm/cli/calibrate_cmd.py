"""``spm calibrate stereo|hand-eye``: the stereo rig and the camera-to-robot transform."""

from __future__ import annotations

import argparse
import glob
import re
from pathlib import Path

from spm.cli.common import UsageError, print_json


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate the stereo rig or the camera-to-robot transform")
    cs = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    s = cs.add_parser("stereo", help="stereo calibration from checkerboard pairs")
    s.add_argument("--left", required=True, help="glob of the left images (quote it)")
    s.add_argument("--right", required=True, help="glob of the right images")
    s.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6")
    s.add_argument("--square-mm", type=float, required=True, help="side of a board square in mm")
    s.add_argument("-o", "--out", type=Path, required=True, help="calib.yaml to write")
    s.add_argument("--preview", type=Path, help="folder for corner and rectification previews")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=run_stereo)
    h = cs.add_parser("hand-eye", help="camera-to-robot registration from corresponding points")
    h.add_argument("--pairs", type=Path, required=True, help="CSV camera_x_mm,...,robot_z_mm (or _m)")
    h.add_argument("-o", "--out", type=Path, required=True, help="handeye.yaml to write")
    h.add_argument("--json", action="store_true")
    h.set_defaults(func=run_hand_eye)


def run_stereo(args: argparse.Namespace) -> int:
    from spm.calibration.stereo import Board, CalibrationError, calibrate_stereo, write_previews

    m = re.fullmatch(r"(\d+)[xX](\d+)", args.board)
    if not m or int(m.group(1)) < 2 or int(m.group(2)) < 2:
        raise UsageError(f"--board {args.board!r}: expected inner corners COLSxROWS, e.g. 9x6")
    if not args.square_mm > 0:
        raise UsageError("--square-mm must be positive")
    lefts, rights = sorted(glob.glob(args.left)), sorted(glob.glob(args.right))
    if not lefts:
        raise UsageError(f"--left {args.left!r}: no files match")
    if not rights:
        raise UsageError(f"--right {args.right!r}: no files match")
    board = Board(int(m.group(1)), int(m.group(2)), args.square_mm)
    try:
        report = calibrate_stereo([Path(p) for p in lefts], [Path(p) for p in rights], board)
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None
    report.calibration.save(args.out)
    if args.preview is not None:
        write_previews(report, board, args.preview)
    doc = {"out": str(args.out), **report.to_json()}
    if args.json:
        print_json(doc)
    else:
        print(f"{args.out}: RMS {doc['rms_px']:.3f} px over {doc['pairs_used']} pairs (left {doc['left_rms_px']:.3f}, right {doc['right_rms_px']:.3f}); "
              f"rectified row mismatch {doc['row_mismatch_px']:.3f} px; baseline {doc['baseline_mm']:.2f} mm")
        for r in doc["rejected"]:
            print(f"  rejected (outlier, RMS {r['rms_px']:.3f} px): {r['left']} / {r['right']}")
        for r in doc["no_board"]:
            print(f"  no board found: {r['left']} / {r['right']}")
    return 0


def run_hand_eye(args: argparse.Namespace) -> int:
    import yaml

    from spm.calibration.hand_eye import read_pairs, register
    from spm.calibration.stereo import CalibrationError

    if not args.pairs.is_file():
        raise UsageError(f"{args.pairs}: no such file")
    try:
        cam, rob = read_pairs(args.pairs)
        result = register(cam, rob)
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None
    doc = result.to_yaml_dict()
    args.out.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None), encoding="utf-8")
    if args.json:
        print_json({"out": str(args.out), **doc})
    else:
        print(f"{args.out}: RMS {doc['rms_mm']:.3f} mm over {doc['n_points']} points" + (f"; outliers rejected: rows {', '.join(str(i + 2) for i in doc['outliers'])}" if doc["outliers"] else ""))
    return 0
