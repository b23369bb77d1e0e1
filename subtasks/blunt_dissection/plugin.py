"""The blunt-dissection plugin: the ``blunt_dissection`` subtask, its perception component and the
``spm locate`` command. A built-in, loaded like the others (``spm.plugins.DEFAULT_PLUGINS``); the
entry-point path of third-party plugins is proven by ``tests/example_plugin``.
"""

from __future__ import annotations

from typing import Any

from spm.hookspecs import hookimpl
from spm.perception import PerceptionPlugin, PerceptionResult
from spm_builtins.subtasks.blunt_dissection.locate_cmd import Locate


class DissectionProfile(PerceptionPlugin):
    """The reference paper's dissection profile and next target on a stereo frame.

    ``process(frame, params, calibration, start_px, end_px, recent_targets)``: ``frame`` a
    ``StereoFrame``; ``calibration`` a ``StereoCalibration`` (rectified pinhole for a rectified
    pair). Data: the profile (px, mm), groove depth, target, exposure, every intermediate.
    """

    name = "dissection_profile"
    summary = "dissection profile between two tissue layers, the next target and exposure (Elek, Nagy 2017)"

    @property
    def Params(self):  # the plugin attribute name
        from spm_builtins.subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams

        return BluntDissectionPerceptionParams

    def process(self, frame: Any, params, calibration=None, start_px=None, end_px=None, recent_targets=()) -> PerceptionResult:
        from spm_builtins.subtasks.blunt_dissection.pipeline import DissectionPipeline

        located = DissectionPipeline(calibration, params).locate(frame.left, frame.right, start_px, end_px, recent_targets)
        return located.result.to_perception_result()


@hookimpl
def spm_register_perception(register):
    register(DissectionProfile())


@hookimpl
def spm_register_subtasks(register):
    from spm_builtins.subtasks.blunt_dissection.subtask import BluntDissection

    register(BluntDissection())


@hookimpl
def spm_register_commands(register):
    register(Locate())
