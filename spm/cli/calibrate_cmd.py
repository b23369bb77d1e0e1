"""``spm calibrate stereo|hand-eye|collect-hand-eye``: the stereo rig and the camera-to-robot transform."""

from __future__ import annotations

import argparse
import glob
import re
import signal
import sys
from pathlib import Path

from spm.calibration import BOARD_CORNERS, POSES, SQUARE_MM
from spm.cli.common import UsageError, counted, finite_float, float_in, input_file, int_in, output_file, output_folder, positive_float, print_json, writing


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate the stereo rig or the camera-to-robot transform")
    cs = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    s = cs.add_parser("stereo", help="stereo calibration from checkerboard pairs")
    s.add_argument("--left", required=True, help="glob of the left images (quote it)")
    s.add_argument("--right", required=True, help="glob of the right images")
    s.add_argument("--board", type=board_arg, required=True, help="inner corners COLSxROWS, e.g. 9x6")
    s.add_argument("--square-mm", type=square_mm_arg, required=True, help="side of a board square in mm")
    s.add_argument("-o", "--out", type=output_file, required=True, help="calib.yaml to write")
    s.add_argument("--preview", type=output_folder, help="folder for corner and rectification previews")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=run_stereo)
    h = cs.add_parser("hand-eye", help="camera-to-robot registration from corresponding points")
    h.add_argument(
        "--pairs", type=input_file, required=True,
        help="CSV camera_x_mm,...,robot_z_mm (or _m); UTF-8 (with or without a byte-order mark), UTF-16 with a byte-order mark, or Windows-1252; separated by commas, semicolons or tabs",
    )
    h.add_argument("-o", "--out", type=output_file, required=True, help="handeye.yaml to write")
    h.add_argument("--json", action="store_true")
    h.set_defaults(func=run_hand_eye)
    c = cs.add_parser(
        "collect-hand-eye",
        help="move an arm through poses and triangulate its tool-tip marker: the pairs for hand-eye",
        description="Validate WORKFLOW, create its backend, and move ARM through N poses inside its workspace (every command "
        "limit-checked by the guarded arm), where the camera sees a small checkerboard on the tool tip; at each, triangulate "
        "the board's centre from the rectified stereo pair and read the arm's measured tip position. Writes the CSV that "
        "spm calibrate hand-eye --pairs reads (camera point in the rectified left camera frame, robot point in the arm's "
        "base frame, mm). The arm returns to its safe pose at the end, and on any error or Ctrl-C. Exit codes: 0 done; "
        "1 a backend fault (arms safe-stopped); 2 bad input or fewer than 3 poses with the marker; 130 interrupted.",
    )
    c.add_argument("workflow")
    c.add_argument("--arm", required=True, help="the arm carrying the marker (a key of setup.arms)")
    c.add_argument("--poses", type=int_in(*POSES, "poses"), required=True, metavar="N", help=f"number of poses ({POSES[0]} to {POSES[1]}; 10 or more recommended)")
    c.add_argument("-o", "--out", type=output_file, required=True, help="pairs CSV to write")
    c.add_argument("--camera", help="a key of setup.cameras (default: the first)")
    c.add_argument("--board", type=board_arg, default=(3, 3), help="inner corners COLSxROWS of the tool-tip board (default 3x3)")
    c.add_argument("--square-mm", type=square_mm_arg, default=2.5, help="side of a board square in mm (default 2.5)")
    c.add_argument("--seed", type=int, help="seed of the poses and of simulated noise")
    c.add_argument("--speed-mm-s", type=positive_float, help="speed of the moves (default 20 mm/s or the arm's limit if lower)")
    c.add_argument("--depth-mm", type=depth_mm_arg, help="NEAR,FAR: camera-z range of the poses (default: in front of the scene, as a simulator reports it)")
    c.add_argument("--backend", help="override setup.backend")
    c.add_argument("--record", type=output_folder, help="folder for a run record of the session (events.jsonl, summary.json)")
    c.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=run_collect_hand_eye)


def board_arg(text: str) -> tuple[int, int]:
    """argparse type of ``--board``: ``COLSxROWS`` inner corners, each within :data:`BOARD_CORNERS`."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    lo, hi = BOARD_CORNERS
    if not m:
        raise argparse.ArgumentTypeError(f"{text!r}: expected inner corners COLSxROWS, e.g. 9x6")
    cols, rows = (int(d) if len(d) <= 6 else hi + 1 for d in m.groups())  # int() of 4,301 digits raises
    if not (lo <= cols <= hi and lo <= rows <= hi):
        raise argparse.ArgumentTypeError(f"{text!r}: expected inner corners COLSxROWS, each {lo} to {hi}, e.g. 9x6")
    return cols, rows


square_mm_arg = float_in(*SQUARE_MM, "mm")
"""argparse type of ``--square-mm``: a finite side in :data:`SQUARE_MM`."""


def depth_mm_arg(text: str) -> tuple[float, float]:
    """argparse type of ``--depth-mm``: ``NEAR,FAR`` in mm, finite, with 0 < NEAR < FAR."""
    parts = text.split(",")
    try:
        near, far = (finite_float(p) for p in parts)
    except (ValueError, argparse.ArgumentTypeError):
        raise argparse.ArgumentTypeError(f"{text!r}: expected NEAR,FAR in mm with 0 < NEAR < FAR") from None
    if not 0 < near < far:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NEAR,FAR in mm with 0 < NEAR < FAR")
    return near, far


def _board(size: tuple[int, int], square_mm: float):
    from spm.calibration.stereo import Board

    return Board(size[0], size[1], square_mm)


def run_stereo(args: argparse.Namespace) -> int:
    from spm.calibration.stereo import CalibrationError, calibrate_stereo, write_previews

    board = _board(args.board, args.square_mm)
    lefts, rights = sorted(glob.glob(args.left)), sorted(glob.glob(args.right))
    if not lefts:
        raise UsageError(f"--left {args.left!r}: no files match")
    if not rights:
        raise UsageError(f"--right {args.right!r}: no files match")
    if lefts == rights:
        raise UsageError(f"--left {args.left!r} and --right {args.right!r} match the same {counted(len(lefts), 'file')}: give each camera's images")
    try:
        report = calibrate_stereo([Path(p) for p in lefts], [Path(p) for p in rights], board)
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None
    with writing("-o", args.out):
        report.calibration.save(args.out)
    if args.preview is not None:
        with writing("--preview", args.preview):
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

    try:
        cam, rob = read_pairs(args.pairs)
        result = register(cam, rob)
    except CalibrationError as exc:
        raise UsageError(f"--pairs {exc}") from None
    doc = result.to_yaml_dict()
    with writing("-o", args.out):
        args.out.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None), encoding="utf-8")
    if args.json:
        print_json({"out": str(args.out), **doc})
    else:
        print(f"{args.out}: RMS {doc['rms_mm']:.3f} mm over {doc['n_points']} points" + (f"; outliers rejected: rows {', '.join(str(i + 2) for i in doc['outliers'])}" if doc["outliers"] else ""))
    return 0


def _sigterm(signum, frame):
    raise KeyboardInterrupt


def run_collect_hand_eye(args: argparse.Namespace) -> int:
    from spm.backend import BackendError
    from spm.calibration.collect import CollectError, CollectSettings, collect_hand_eye
    from spm.cli.common import report_workflow_error
    from spm.diagnostics import WorkflowError
    from spm.plan.validate import validate_file

    board = _board(args.board, args.square_mm)
    depth = args.depth_mm
    if args.record is not None and args.record.exists() and any(args.record.iterdir()):
        raise UsageError(f"--record {args.record}: already holds files; choose another folder")
    try:
        wf = validate_file(args.workflow, backend=args.backend)
    except WorkflowError as exc:
        return report_workflow_error(exc, args.json)
    settings = CollectSettings(args.arm, args.poses, args.camera, board, args.seed, args.speed_mm_s, depth)
    recorder = None
    if args.record is not None:
        from spm.run.record import RunRecorder

        recorder = RunRecorder(args.record)
    show = not (args.quiet or args.json)
    previous = signal.signal(signal.SIGTERM, _sigterm)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C always stops the arm safely
    status, reason, result = "failed", None, None
    try:
        result = collect_hand_eye(wf, settings, recorder, _progress(args.poses) if show else None)
        status = "succeeded"
    except CollectError as exc:
        reason = str(exc)
        raise UsageError(reason) from None
    except BackendError as exc:
        reason = f"backend {wf.backend}: {exc}"
        print(f"spm: error: {reason}; every connected arm was safe-stopped", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        status, reason = "aborted", "interrupted by the operator"
        print("spm: interrupted; the arms were safe-stopped", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
        if recorder is not None:
            summary = {"status": status, "reason": reason, "workflow": str(wf.path), "arm": args.arm, "out": str(args.out)}
            if result is not None:
                summary.update(result.to_json())
            recorder.write_summary(summary)
            recorder.close()
    with writing("-o", args.out):
        result.write_csv(args.out)
    doc = {"out": str(args.out), **result.to_json()}
    if args.json:
        print_json(doc)
    elif not args.quiet:
        skipped = f" ({len(result.skipped)} skipped)" if result.skipped else ""
        back = "back at its safe pose" if result.safe else "NOT at its safe pose"
        print(f"{args.out}: {len(result.used)} pairs from {len(result.poses)} poses{skipped}; {args.arm} {back}")
    return 0


def _progress(total: int):
    def listener(event: dict) -> None:
        kind = event["type"]
        if kind == "marker":
            c, r = event["camera_mm"], event["robot_mm"]
            print(f"pose {event['pose']:>3}/{total}: marker at [{c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f}] mm (camera), tool at [{r[0]:.2f}, {r[1]:.2f}, {r[2]:.2f}] mm ({event['arm']})", flush=True)
        elif kind == "pose_skipped":
            print(f"pose {event['pose']:>3}/{total}: skipped: {event['reason']}", flush=True)
        elif kind == "safe_stop" and not event.get("already_safe"):
            print(f"safe stop {event['arm']}: {event['reason']}", flush=True)

    return listener
