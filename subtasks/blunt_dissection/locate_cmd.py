"""``spm locate``: the blunt-dissection perception on any recorded stereo pair.

Exit codes: 0 a target was found, 1 refused (the JSON says why), 2 bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from spm.cli.command import Command
from spm.cli.common import UsageError, print_json


def _point(text: str) -> tuple[float, float]:
    try:
        u, v = (float(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected U,V in pixels, got {text!r}") from None
    return u, v


class Locate(Command):
    name = "locate"
    summary = "find the dissection profile and the next target on a stereo pair"

    def add_arguments(self, p: argparse.ArgumentParser) -> None:
        p.add_argument("left", type=Path)
        p.add_argument("right", type=Path)
        p.add_argument("--start", type=_point, required=True, metavar="U,V", help="start of the dissection line, left-image px")
        p.add_argument("--end", type=_point, required=True, metavar="U,V", help="end of the dissection line, left-image px")
        p.add_argument("--calib", type=Path, help="calibration YAML; the pair is rectified and --start/--end mapped")
        p.add_argument("--focal-px", type=float, help="focal length of a rectified pair (without --calib)")
        p.add_argument("--baseline-mm", type=float, help="baseline of a rectified pair (without --calib)")
        p.add_argument("--cx", type=float, help="principal point x (default: the image centre)")
        p.add_argument("--cy", type=float, help="principal point y (default: the image centre)")
        p.add_argument("--params", type=Path, help="perception parameters YAML (stereo: ..., profile: ...)")
        p.add_argument("--json", action="store_true", help="print exactly one JSON object")
        p.add_argument("--preview", type=Path, help="write the left image with the line, profile and target")

    def run(self, args: argparse.Namespace) -> int:
        import cv2

        from spm.cli.disparity_cmd import read_image
        from spm.perception.calibration import StereoCalibration
        from subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams, DissectionPipeline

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
            if args.focal_px or args.baseline_mm:
                raise UsageError("give either --calib or --focal-px/--baseline-mm, not both")
            try:
                calib = StereoCalibration.load(args.calib)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
            if calib.image_size != [w, h]:
                raise UsageError(f"{args.calib} is for {calib.image_size[0]}x{calib.image_size[1]} images, the pair is {w}x{h}")
            rectify = True
        else:
            if args.focal_px is None or args.baseline_mm is None:
                raise UsageError("without --calib, give --focal-px and --baseline-mm of the rectified pair")
            if args.focal_px <= 0 or args.baseline_mm <= 0:
                raise UsageError("--focal-px and --baseline-mm must be positive")
            calib = StereoCalibration.rectified_pinhole((w, h), args.focal_px, args.baseline_mm, args.cx, args.cy)
            rectify = False
        try:
            located = DissectionPipeline(calib, params, rectify=rectify).locate(left, right, args.start, args.end)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        result = located.result
        if args.preview is not None and not cv2.imwrite(str(args.preview), result.draw(located.left_rectified)):
            raise UsageError(f"{args.preview}: cannot write an image there")
        doc = result.to_json()
        if args.json:
            print_json(doc)
        elif result.status == "ok":
            t = doc["target"]
            print(f"target at {t['px'][0]:.1f},{t['px'][1]:.1f} px = [{', '.join(f'{x:.1f}' for x in t['mm'])}] mm; confidence {doc['confidence']:.2f}; exposed: {'yes' if doc['exposed'] else 'no'}")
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
            raise UsageError(f"{path}: cannot read: {exc}") from None
        except yaml.YAMLError as exc:
            raise UsageError(f"{path}: not YAML: {exc}") from None
        try:
            return model.model_validate(data)
        except ValidationError as exc:
            problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
            raise UsageError(f"{path}: {problems}") from None
