"""Whether a run's surgeon hand-overs wait for the operator: an explicit property of the run.

A backend that drives real hardware (:attr:`spm.backend.BackendPlugin.drives_hardware`, the dVRK
even against ``spm dvrk-sim``) always asks, unless the operator says otherwise on the command line
(``spm run --yes``); a simulator does not ask unless told to (``spm run --ask``). Never inferred
from the backend's clock or capabilities. The reason is recorded with every hand-over.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HandOvers:
    """``confirm``: each hand-over waits for the operator's yes; ``why``: the reason, in the record."""

    confirm: bool
    why: str

    @classmethod
    def for_backend(cls, plugin, operator: bool | None = None) -> HandOvers:
        """The policy of a run on ``plugin`` (a :class:`~spm.backend.BackendPlugin`).

        ``operator``: what the command line said: False (``--yes``: never ask), True (``--ask``:
        always ask), None (the backend's default: ask on hardware only)."""
        what = f"the {plugin.name} backend"
        if operator is False:
            return cls(False, f"--yes given; {what} {'drives real hardware' if plugin.drives_hardware else 'is a simulator'}")
        if operator is True:
            return cls(True, "--ask given")
        if plugin.drives_hardware:
            return cls(True, f"{what} drives real hardware")
        return cls(False, f"{what} is a simulator, no surgeon is there")
