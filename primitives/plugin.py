"""Registers the built-in primitives."""

from spm.hookspecs import hookimpl
from spm_builtins.primitives.jaw import CloseJaw, Grasp, OpenJaw, Release
from spm_builtins.primitives.motion import Hold, MoveRelative, MoveTo, Penetrate, PullOut, Retreat

PRIMITIVES = (MoveTo, MoveRelative, Penetrate, PullOut, OpenJaw, CloseJaw, Grasp, Release, Retreat, Hold)


@hookimpl
def spm_register_primitives(register):
    for cls in PRIMITIVES:
        register(cls())
