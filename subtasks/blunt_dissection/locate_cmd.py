"""``spm locate``: the blunt-dissection perception on any recorded stereo pair.

Exit codes: 0 a target was found, 1 refused (the JSON says why), 2 bad input.

The stereo search range: ``--min-disparity``/``--num-disparities``, else ``--depth-range-mm``
through the rig, else the parameter file's ``stereo.disparity`` range, else a coarse pass over the
band around the line (see :func:`spm.cli.disparity_cmd.choose_search_range`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, cast

from spm.cli.command import Command
from spm.cli.common import UsageError, finite_float, input_file, output_image, positive_float, print_json, write_image
from spm.cli.disparity_cmd import add_search_range_arguments

if TYPE_CHECKING:
    import numpy as np

    from spm.perception.disparity import CoarseRange, RangeCheck
    from spm.perception.params import DisparityParams
    from spm_builtins.subtasks.blunt_dissection.perception import DissectionResult
    from spm_builtins.subtasks.blunt_dissection.pipeline import DissectionPipeline, Located


def _point(text: str) -> tuple[float, float]:
    """argparse type of ``--start``/``--end``: ``U,V`` in px, both finite."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected U,V in pixels, got {text!r}")
    u, v = (finite_float(p) for p in parts)
    return u, v


class Locate(Command):
    name = "locate"
    summary = "find the dissection profile and the next target on a stereo pair"

    def add_arguments(self, p: argparse.ArgumentParser) -> None:
        p.add_argument("left", type=Path)
        p.add_argument("right", type=Path)
        p.add_argument("--start", type=_point, required=True, metavar="U,V", help="start of the dissection line, left-image px")
        p.add_argument("--end", type=_point, required=True, metavar="U,V", help="end of the dissection line, left-image px")
        p.add_argument("--calib", type=input_file, help="calibration YAML; the pair is rectified and --start/--end mapped")
        p.add_argument("--focal-px", type=positive_float, help="focal length of a rectified pair, px (without --calib)")
        p.add_argument("--baseline-mm", type=positive_float, help="baseline of a rectified pair, mm (without --calib)")
        p.add_argument("--cx", type=finite_float, help="principal point x, px (default: the image centre)")
        p.add_argument("--cy", type=finite_float, help="principal point y, px (default: the image centre)")
        p.add_argument("--params", type=input_file, help="perception parameters YAML (stereo: ..., profile: ...)")
        add_search_range_arguments(p)
        p.add_argument("--json", action="store_true", help="print exactly one JSON object")
        p.add_argument("--preview", type=output_image, help="write the left image with the line, profile and target (.png, .jpg, ...)")

    def run(self, args: argparse.Namespace) -> int:
        from spm.cli.disparity_cmd import RANGE_FIX, checked_rig, choose_search_range, load_calibration, print_warnings, read_image
        from spm.perception.calibration import StereoCalibration
        from spm.perception.disparity import check_search_range
        from spm_builtins.subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams, DissectionPipeline

        left, right = read_image(args.left), read_image(args.right)
        if left.shape != right.shape:
            raise UsageError(f"{args.left} is {left.shape[1]}x{left.shape[0]} but {args.right} is {right.shape[1]}x{right.shape[0]}: not a stereo pair")
        h, w = left.shape[:2]
        for flag, (u, v) in (("--start", args.start), ("--end", args.end)):
            if not (0 <= u <= w - 1 and 0 <= v <= h - 1):
                raise UsageError(f"{flag} {u:g},{v:g} is outside the {w}x{h} image")
        if args.start == args.end:
            raise UsageError("--start and --end are the same point: a dissection line needs two")
        params = self._params(args.params, BluntDissectionPerceptionParams)
        if args.calib is not None:
            if args.focal_px is not None or args.baseline_mm is not None:
                raise UsageError("give either --calib or --focal-px/--baseline-mm, not both")
            calib = load_calibration(args.calib)
            if calib.image_size != [w, h]:
                raise UsageError(f"--calib {args.calib} is for {calib.image_size[0]}x{calib.image_size[1]} images, the pair is {w}x{h}")
            rectify = True
        else:
            if args.focal_px is None or args.baseline_mm is None:
                raise UsageError("without --calib, give --focal-px and --baseline-mm of the rectified pair")
            checked_rig(args.focal_px, args.baseline_mm, (w, h), args.cx, args.cy)
            calib = StereoCalibration.rectified_pinhole((w, h), args.focal_px, args.baseline_mm, args.cx, args.cy)
            rectify = False
        pipeline = DissectionPipeline(calib, params, rectify=rectify)
        rectifier = pipeline.stereo.rectifier
        rig = (rectifier.rect.focal_px, rectifier.rect.baseline_mm) if rectifier is not None else cast("tuple[float, float]", (args.focal_px, args.baseline_mm))  # given: checked above
        fields_set = params.stereo.disparity.model_fields_set
        choice = choose_search_range(args, params.stereo.disparity, rig, w, lambda: coarse_pass_on_band(pipeline, left, right, args.start, args.end), fields_set)
        use_search_range(pipeline, choice.params)
        try:
            located = pipeline.locate(left, right, args.start, args.end)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        check = check_search_range(located.disparity, choice.search_range, band_box(pipeline, located))
        warning = check.warning(RANGE_FIX)
        warnings = choice.warnings + ([warning] if warning else [])
        result = blame_search_range(located.result, check)
        if args.preview is not None:
            write_image("--preview", args.preview, result.draw(located.left_rectified))
        print_warnings(warnings)
        doc = {**result.to_json(), "search_range_px": choice.search_range.to_json(), "search_range_source": choice.search_range.source, "warnings": warnings}
        if args.json:
            print_json(doc)
        elif result.status == "ok":
            t = doc["target"]
            print(f"target at {t['px'][0]:.1f},{t['px'][1]:.1f} px = [{', '.join(f'{x:.1f}' for x in t['mm'])}] mm, expected error {t['expected_error_mm']:.2f} mm; "
                  f"confidence {doc['confidence']:.3f}; exposed: {'yes' if doc['exposed'] else 'no'}")
        else:
            print(f"refused: {result.reason} (confidence {doc['confidence']:.2f})")
        return 0 if result.status == "ok" else 1

    @staticmethod
    def _params(path: Path | None, model):
        if path is None:
            return model()
        import yaml
        from pydantic import ValidationError

        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        except OSError as exc:
            raise UsageError(f"--params {path}: cannot read: {exc.strerror or exc}") from None
        except UnicodeDecodeError as exc:
            raise UsageError(f"--params {path}: not a YAML text file (not UTF-8: byte {exc.object[exc.start]:#04x} at offset {exc.start})") from None
        except yaml.YAMLError as exc:
            raise UsageError(f"--params {path}: not YAML: {exc}") from None
        try:
            return model.model_validate(data)
        except ValidationError as exc:
            problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'the file'}: {e['msg'].removeprefix('Value error, ')}" for e in exc.errors())
            raise UsageError(f"--params {path}: {problems}") from None


def coarse_pass_on_band(pipeline: DissectionPipeline, left: np.ndarray, right: np.ndarray, start_px: tuple[float, float], end_px: tuple[float, float]) -> CoarseRange:
    """:func:`spm.perception.disparity.coarse_search_range` of the (rectified) pair over the band
    the profile finder reads (the whole image if ``roi_only`` is off, or the band too flat).
    ``start_px``/``end_px``: the line's ends in the raw left image. On 60 rendered phantom scenes
    (f 650-1500 px, 250-500 mm, five textures, random rotation and tilt) the band's range and the
    whole image's both held the band's true disparities every time; the band's was narrower
    (49 px wide on average against 58), so the full match costs less."""
    from spm.perception.disparity import coarse_search_range

    rectifier = pipeline.stereo.rectifier
    if rectifier is not None:
        left, right = rectifier.rectify(left, right)
    start, end = pipeline.map_points([start_px, end_px])
    return coarse_search_range(left, right, pipeline.params.stereo.disparity, pipeline.roi(start, end, left.shape[:2]))


def use_search_range(pipeline: DissectionPipeline, disparity_params: DisparityParams) -> None:
    """Make ``pipeline`` match with ``disparity_params``: its stereo stage holds the same
    ``StereoParams`` object as ``pipeline.params.stereo`` and reads it at every frame."""
    pipeline.params.stereo.disparity = disparity_params
    assert pipeline.stereo.params is pipeline.params.stereo


def band_box(pipeline: DissectionPipeline, located: Located) -> tuple[slice, slice] | None:
    """Rows and columns (rectified left px) of the band that was matched; None: the whole image."""
    h, w = located.disparity.shape
    roi = pipeline.roi(located.start_px, located.end_px, (h, w))
    if roi is None:
        return None
    x0, y0, x1, y1 = roi
    return slice(max(0, y0), max(1, min(y1, h))), slice(max(0, x0), max(1, min(x1, w)))


def blame_search_range(result: DissectionResult, check: RangeCheck) -> DissectionResult:
    """``result`` with its refusal reason naming the search range and the fix when the range is the
    likely cause: the disparities pile up at its ends, or nothing was matched near an end point."""
    import math
    from dataclasses import replace

    from spm.cli.disparity_cmd import RANGE_FIX

    if result.status != "refused":
        return result
    unmatched_end = next((name for name, d in (("start", result.start_disparity_px), ("end", result.end_disparity_px)) if not (math.isfinite(d) and d > 0)), None)
    if check.suspicious:
        evidence = check.evidence(name_range=False)
    elif unmatched_end is not None:
        evidence = f"no valid disparity near the {unmatched_end} point"
    else:
        return result
    why = f"the stereo search range {check.search_range.label()} is the likely cause ({evidence}): {RANGE_FIX}"
    return replace(result, reason=f"{result.reason}; {why}")
