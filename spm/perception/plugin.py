"""Registers the built-in generic perception components (OpenCV is loaded only when one runs)."""

from typing import Any

from spm.hookspecs import hookimpl
from spm.perception import PerceptionPlugin, PerceptionResult
from spm.perception.params import StereoParams


class StereoDisparity(PerceptionPlugin):
    """Dense disparity of a stereo frame with a confidence and, below threshold, a refusal.

    Input: a ``StereoFrame`` (raw if ``calibration`` is given, else taken as rectified). Output
    data: ``disparity`` (float32 px, NaN invalid, left-aligned), ``confidence_map``, ``Q``.
    """

    name = "stereo_disparity"
    summary = "semi-global matching disparity with left-right check, confidence and refusal"
    Params = StereoParams

    def process(self, frame: Any, params: StereoParams, calibration=None) -> PerceptionResult:
        from spm.perception.stereo import StereoPipeline

        return StereoPipeline(calibration, params).process(frame.left, frame.right)


@hookimpl
def spm_register_perception(register):
    register(StereoDisparity())
