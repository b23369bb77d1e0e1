"""``spm disparity LEFT RIGHT -o OUT.npy``: dense disparity of a stereo pair."""

from __future__ import annotations

import argparse
from pathlib import Path

from spm.cli.common import UsageError, print_json


def add_parser(sub) -> None:
    p = sub.add_parser("disparity", help="dense disparity of a stereo pair (float32 px, NaN invalid, left-aligned)")
    p.add_argument("left", type=Path)
    p.add_argument("right", type=Path)
    p.add_argument("-o", "--out", type=Path, required=True, help="output .npy (float32 H x W, NaN where invalid)")
    p.add_argument("--calib", type=Path, help="calibration YAML: rectify the pair first (else it is taken as rectified)")
    p.add_argument("--num-disparities", type=int, help="search range in px (a multiple of 16; default 64)")
    p.add_argument("--preview", type=Path, help="write a colour-mapped PNG of the disparity")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=run)


def read_image(path: Path):
    import cv2

    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # no TIFF tag chatter
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UsageError(f"{path}: not an image OpenCV can read")
    return img


def colourise(disparity, range_px: tuple[float, float] | None = None):
    """A JET-coloured 8-bit image of ``disparity`` (black where invalid), stretched over
    ``range_px`` (default: the 1st to 99th percentile of the valid disparities)."""
    import cv2
    import numpy as np

    valid = np.isfinite(disparity)
    if range_px is None:
        sample = disparity[::4, ::4]  # percentiles of a subsample: full-image percentiles are slow
        sample = sample[np.isfinite(sample)]
        range_px = (float(np.percentile(sample, 1)), float(np.percentile(sample, 99))) if sample.size else (0.0, 1.0)
    lo, hi = range_px
    hi = max(hi, lo + 1e-3)
    d = np.where(valid, disparity, lo).astype(np.float32)
    np.clip(d, lo, hi, out=d)
    scaled = cv2.convertScaleAbs(d, alpha=255.0 / (hi - lo), beta=-lo * 255.0 / (hi - lo))
    colour = cv2.applyColorMap(scaled, cv2.COLORMAP_JET)
    colour[~valid] = 0
    return colour


def run(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from spm.perception.calibration import StereoCalibration
    from spm.perception.disparity import compute_disparity
    from spm.perception.params import DisparityParams
    from spm.perception.rectify import Rectifier

    left, right = read_image(args.left), read_image(args.right)
    if left.shape != right.shape:
        raise UsageError(f"{args.left} is {left.shape[1]}x{left.shape[0]} but {args.right} is {right.shape[1]}x{right.shape[0]}: not a stereo pair")
    try:
        params = DisparityParams(**({"num_disparities": args.num_disparities} if args.num_disparities is not None else {}))
    except ValueError as exc:
        raise UsageError(f"--num-disparities: {exc.errors()[0]['msg'] if hasattr(exc, 'errors') else exc}") from None
    if args.calib is not None:
        try:
            calib = StereoCalibration.load(args.calib)
            left, right = Rectifier(calib).rectify(left, right)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    result = compute_disparity(left, right, params)
    disparity = result.disparity
    out = args.out if args.out.suffix == ".npy" else args.out.with_suffix(args.out.suffix + ".npy")
    if not out.parent.exists():
        raise UsageError(f"{out.parent}: no such folder")
    np.save(out, disparity.astype(np.float32))
    if args.preview is not None:
        if not cv2.imwrite(str(args.preview), colourise(disparity)):
            raise UsageError(f"{args.preview}: cannot write a PNG there")
    valid = np.isfinite(disparity)
    summary = {
        "out": str(out),
        "shape": list(disparity.shape),
        "valid_fraction": round(float(valid.mean()), 4),
        "disparity_px": {"min": float(np.nanmin(disparity)) if valid.any() else None, "median": float(np.nanmedian(disparity)) if valid.any() else None, "max": float(np.nanmax(disparity)) if valid.any() else None},
        "timings_ms": {k: round(v, 2) for k, v in result.timings_ms.items()},
        "rectified": args.calib is not None,
    }
    if args.json:
        print_json(summary)
    else:
        d = summary["disparity_px"]
        print(f"{out}: {disparity.shape[1]}x{disparity.shape[0]} float32, {summary['valid_fraction']:.1%} valid" + (f", {d['min']:.1f}..{d['max']:.1f} px (median {d['median']:.1f})" if d["min"] is not None else ""))
    return 0
