"""``spm disparity LEFT RIGHT -o OUT.npy``: dense disparity of a stereo pair.

Also the search-range plumbing ``spm locate`` shares: ``--depth-range-mm``, ``--min-disparity``,
``--num-disparities``, the choice between them and the coarse pass, and the warnings.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Set
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from spm.cli.common import UsageError, input_file, output_file, output_image, positive_float, print_json, write_image, writing
from spm.perception.colour_map import colourise

if TYPE_CHECKING:
    from spm.perception.disparity import CoarseRange, SearchRange
    from spm.perception.params import DisparityParams

RANGE_FIX = "give --depth-range-mm NEAR,FAR (with --focal-px/--baseline-mm or --calib) or --min-disparity/--num-disparities"
"""How to fix a search range that misses the scene, named by every warning and refusal about it."""


def add_parser(sub) -> None:
    p = sub.add_parser("disparity", help="dense disparity of a stereo pair (float32 px, NaN invalid, left-aligned)")
    p.add_argument("left", type=Path)
    p.add_argument("right", type=Path)
    p.add_argument("-o", "--out", type=output_file, required=True, help="output .npy (float32 H x W, NaN where invalid)")
    p.add_argument("--calib", type=input_file, help="calibration YAML: rectify the pair first (else it is taken as rectified)")
    p.add_argument("--focal-px", type=positive_float, help="focal length of a rectified pair, px (without --calib; for --depth-range-mm)")
    p.add_argument("--baseline-mm", type=positive_float, help="baseline of a rectified pair, mm (without --calib; for --depth-range-mm)")
    add_search_range_arguments(p)
    p.add_argument("--preview", type=output_image, help="write a colour-mapped image of the disparity (.png, .jpg, ...)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=run)


# ------------------------------------------------------------------------------- search range flags
def depth_range_arg(text: str) -> tuple[float, float]:
    """argparse type of ``--depth-range-mm``: ``NEAR,FAR`` in mm with 0 < NEAR < FAR (both finite)."""
    parts = text.split(",")
    try:
        near, far = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NEAR,FAR in mm (e.g. 300,400), got {text!r}") from None
    if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
        raise argparse.ArgumentTypeError(f"need 0 < NEAR < FAR (mm, finite), got {text!r}")
    return near, far


def add_search_range_arguments(p: argparse.ArgumentParser) -> None:
    """``--depth-range-mm``, ``--min-disparity`` and ``--num-disparities`` (see :func:`choose_search_range`)."""
    p.add_argument("--depth-range-mm", type=depth_range_arg, metavar="NEAR,FAR",
                   help="nearest and farthest depth of the scene, mm: sets the search range through d = f B / Z (needs the focal length and baseline)")
    p.add_argument("--min-disparity", type=int, metavar="PX", help="smallest disparity searched, px (wins over --depth-range-mm and the coarse pass)")
    p.add_argument("--num-disparities", type=int, metavar="PX", help="search range width, px, a multiple of 16 (wins over --depth-range-mm and the coarse pass)")


@dataclass
class RangeChoice:
    """The search range to match with, how it was chosen, and what the user should know about it."""

    search_range: SearchRange
    params: DisparityParams
    """The matcher settings with that range."""
    warnings: list[str] = field(default_factory=list)
    coarse_ms: float | None = None
    """Time of the coarse pass, ms, when it ran."""


def explicit_range(args: argparse.Namespace, base: DisparityParams, fields_set: Set[str]) -> SearchRange | None:
    """The range given by ``--min-disparity``/``--num-disparities`` (the other one from ``base``),
    or else by ``base`` itself when its ``fields_set`` (a parameter file) names either; None otherwise."""
    from spm.perception.disparity import SearchRange

    given = {k: v for k, v in (("min_disparity", args.min_disparity), ("num_disparities", args.num_disparities)) if v is not None}
    if not given and not ({"min_disparity", "num_disparities"} & fields_set):
        return None
    lo, num = given.get("min_disparity", base.min_disparity), given.get("num_disparities", base.num_disparities)
    return SearchRange(lo, num, "explicit")


def depth_search_range(depth_range_mm: tuple[float, float], focal_px: float, baseline_mm: float, width_px: int) -> tuple[SearchRange, list[str]]:
    """The range covering ``depth_range_mm`` (near, far; mm) for a rig of ``focal_px`` and
    ``baseline_mm``, cut at the image width (``width_px``), and a warning if it had to be cut."""
    from spm.perception.disparity import SearchRange, disparity_range, round_up_to_16

    near, far = depth_range_mm
    lo, num = disparity_range(focal_px, baseline_mm, near, far)
    flag = f"--depth-range-mm {near:g},{far:g}"
    if lo >= width_px:
        raise UsageError(f"{flag}: the far end gives a disparity of {lo} px or more (f {focal_px:g} px, B {baseline_mm:g} mm), beyond the {width_px} px image width: check the depths and the rig")
    warnings = []
    if lo + num > width_px:
        num = round_up_to_16(width_px - lo)
        warnings.append(f"{flag} asks for disparities up to {focal_px * baseline_mm / near:.0f} px; the search stops at the {width_px} px image width")
    return SearchRange(lo, num, "depth_range"), warnings


def coarse_or_default(run_coarse: Callable[[], CoarseRange], base: DisparityParams) -> tuple[SearchRange, list[str], float]:
    """The coarse pass's range, or ``base``'s (source "default") with a warning when it found none."""
    from spm.perception.disparity import SearchRange

    coarse = run_coarse()
    warnings = []
    found = coarse.search_range
    if found is None:
        found = SearchRange(base.min_disparity, base.num_disparities, "default")
        warnings.append(f"the coarse pass found too few textured pixels to set the search range; searching {found.label()}: {RANGE_FIX}")
    elif coarse.at_coarse_limit:
        warnings.append(f"the coarse pass found disparities up to its own limit ({coarse.coarse_stop_px:.0f} px): the scene may be nearer still; {RANGE_FIX}")
    return found, warnings, coarse.elapsed_ms


def choose_search_range(
    args: argparse.Namespace,
    base: DisparityParams,
    rig: tuple[float, float] | None,
    width_px: int,
    run_coarse: Callable[[], CoarseRange],
    fields_set: Set[str] = frozenset(),
) -> RangeChoice:
    """The search range, first of: ``--min-disparity``/``--num-disparities``; ``--depth-range-mm``
    with the rig's ``(focal_px, baseline_mm)``; a parameter file's own ``min_disparity`` /
    ``num_disparities`` (``fields_set``: the fields it gave); the coarse pass. ``width_px``: the
    (rectified) image width."""
    from pydantic import ValidationError

    warnings: list[str] = []
    coarse_ms = None
    chosen = explicit_range(args, base, set())  # the flags only
    if chosen is None and args.depth_range_mm is not None:
        if rig is not None:
            chosen, warnings = depth_search_range(args.depth_range_mm, rig[0], rig[1], width_px)
        else:
            warnings.append("--depth-range-mm needs the focal length and baseline (--focal-px/--baseline-mm or --calib) to become a disparity range: the coarse pass set it instead")
    if chosen is None:
        chosen = explicit_range(args, base, fields_set)
    if chosen is not None:
        check_range_fits(args, chosen, width_px)
    if chosen is None:
        chosen, coarse_warnings, coarse_ms = coarse_or_default(run_coarse, base)
        warnings += coarse_warnings
    try:
        params = chosen.applied_to(base)
        params = type(base).model_validate(params.model_dump())  # model_copy does not validate
    except ValidationError as exc:
        flag = "--num-disparities" if args.num_disparities is not None else "the search range"
        raise UsageError(f"{flag}: {exc.errors()[0]['msg'].removeprefix('Value error, ')}") from None
    return RangeChoice(chosen, params, warnings, coarse_ms)


def check_range_fits(args: argparse.Namespace, search_range: SearchRange, width_px: int) -> None:
    """Refuse an explicit search range that no pixel of an image ``width_px`` wide can match in: a
    disparity is below the width in magnitude, so ``|min_disparity|`` must be, and
    ``num_disparities`` need not exceed it (rounded up to 16); a wider range only costs time and
    memory (SGBM's cost volume grows with it: 1,048,576 px did not finish in 2 min). The message
    names the flag, or the parameter file's field, that set the value."""
    from spm.perception.disparity import round_up_to_16

    if search_range.source != "explicit":
        return
    lo, num = search_range.min_disparity, search_range.num_disparities
    if abs(lo) >= width_px:
        where = f"--min-disparity {lo}" if args.min_disparity is not None else f"--params stereo.disparity.min_disparity {lo}"
        raise UsageError(f"{where}: beyond the {width_px} px image width, no pixel can match; {RANGE_FIX}")
    widest = round_up_to_16(width_px)
    if num > widest:
        where = f"--num-disparities {num}" if args.num_disparities is not None else f"--params stereo.disparity.num_disparities {num}"
        raise UsageError(f"{where}: a search range wider than the {width_px} px image (at most {widest} px, the width rounded up to 16); {RANGE_FIX}")


def print_warnings(warnings: list[str]) -> None:
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)


def checked_rig(focal_px: float | None, baseline_mm: float | None, image_size_px: tuple[int, int], cx: float | None = None, cy: float | None = None) -> tuple[float, float] | None:
    """``--focal-px`` and ``--baseline-mm`` together, or None when neither is given: a plausible
    rig for images of ``image_size_px`` (width, height): the field of view, the principal point
    ``--cx``/``--cy`` (px, default the image centre) inside the image, the baseline (see
    :mod:`spm.perception.calibration`). The argparse types already made them finite and positive."""
    from spm.perception.calibration import baseline_problem, pinhole_problems

    if focal_px is None and baseline_mm is None:
        return None
    if focal_px is None or baseline_mm is None:
        raise UsageError("give both --focal-px and --baseline-mm")
    w, h = image_size_px
    flags = {"focal": "--focal-px", "principal point": "--cx/--cy"}
    problems = [f"{flags[what]}: {problem}" for what, problem in pinhole_problems(w, h, focal_px, (w - 1) / 2.0 if cx is None else cx, (h - 1) / 2.0 if cy is None else cy)]
    if baseline_problem(baseline_mm):
        problems.append(f"--baseline-mm: {baseline_problem(baseline_mm)}")
    if problems:
        raise UsageError("; ".join(problems))
    return focal_px, baseline_mm


def load_calibration(path: Path, flag: str = "--calib"):
    """The :class:`~spm.perception.calibration.StereoCalibration` in ``path``; a
    :class:`UsageError` naming ``flag``, the file and the problem otherwise."""
    from spm.perception.calibration import StereoCalibration

    try:
        return StereoCalibration.load(path)
    except ValueError as exc:
        raise UsageError(f"{flag} {exc}") from None


# ------------------------------------------------------------------------------- images
def read_image(path: Path):
    import cv2

    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # no TIFF tag chatter
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UsageError(f"{path}: not an image OpenCV can read")
    return img


# ------------------------------------------------------------------------------- the command
def run(args: argparse.Namespace) -> int:
    import numpy as np

    from spm.perception.disparity import check_search_range, coarse_search_range, compute_disparity
    from spm.perception.params import DisparityParams
    from spm.perception.rectify import Rectifier

    left, right = read_image(args.left), read_image(args.right)
    if left.shape != right.shape:
        raise UsageError(f"{args.left} is {left.shape[1]}x{left.shape[0]} but {args.right} is {right.shape[1]}x{right.shape[0]}: not a stereo pair")
    rig = checked_rig(args.focal_px, args.baseline_mm, (left.shape[1], left.shape[0]))
    if args.calib is not None:
        if rig is not None:
            raise UsageError("give either --calib or --focal-px/--baseline-mm, not both")
        rectifier = Rectifier(load_calibration(args.calib))
        try:
            left, right = rectifier.rectify(left, right)
        except ValueError as exc:
            raise UsageError(f"--calib {args.calib}: {exc}") from None
        rig = (rectifier.rect.focal_px, rectifier.rect.baseline_mm)
    base = DisparityParams()
    choice = choose_search_range(args, base, rig, left.shape[1], lambda: coarse_search_range(left, right, base))
    result = compute_disparity(left, right, choice.params)
    disparity = result.disparity
    warning = check_search_range(disparity, choice.search_range).warning(RANGE_FIX)
    warnings = choice.warnings + ([warning] if warning else [])
    out = args.out if args.out.suffix == ".npy" else args.out.with_suffix(args.out.suffix + ".npy")
    with writing("-o", out):
        np.save(out, disparity.astype(np.float32))
    if args.preview is not None:
        write_image("--preview", args.preview, colourise(disparity))
    print_warnings(warnings)
    valid = np.isfinite(disparity)
    timings = {k: round(v, 2) for k, v in result.timings_ms.items()}
    if choice.coarse_ms is not None:
        timings["coarse_pass_ms"] = round(choice.coarse_ms, 2)
    d = {"min": float(np.nanmin(disparity)) if valid.any() else None, "median": float(np.nanmedian(disparity)) if valid.any() else None, "max": float(np.nanmax(disparity)) if valid.any() else None}
    summary = {
        "out": str(out),
        "shape": list(disparity.shape),
        "valid_fraction": round(float(valid.mean()), 4),
        "disparity_px": d,
        "timings_ms": timings,
        "rectified": args.calib is not None,
        "search_range_px": choice.search_range.to_json(),
        "search_range_source": choice.search_range.source,
        "warnings": warnings,
    }
    if args.json:
        print_json(summary)
    else:
        spread = f", {d['min']:.1f}..{d['max']:.1f} px (median {d['median']:.1f})" if d["min"] is not None else ""
        print(f"{out}: {disparity.shape[1]}x{disparity.shape[0]} float32, {summary['valid_fraction']:.1%} valid" + spread
              + f"; searched {choice.search_range.label()} ({choice.search_range.source.replace('_', ' ')})")
    return 0
