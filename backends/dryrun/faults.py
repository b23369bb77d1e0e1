"""Which injected fault fires on which command."""

from __future__ import annotations

from spm_builtins.backends.dryrun.options import CAMERA_FAULTS, FaultSpec


class FaultBook:
    def __init__(self, faults: list[FaultSpec]):
        self.pending = list(faults)
        self.fired: list[FaultSpec] = []

    def take(self, arm: str | None = None, camera: str | None = None, index: int = 0) -> str | None:
        """The kind of the fault due on command ``index`` of this arm or camera, consumed; or None.
        A fault without an arm (camera) fires on whichever arm (camera) reaches its command first."""
        for fault in self.pending:
            on_camera = fault.kind in CAMERA_FAULTS
            device_matches = (arm is not None and not on_camera and fault.arm in (None, arm)) or (
                camera is not None and on_camera and fault.camera in (None, camera)
            )
            if device_matches and fault.at_command == index:
                self.pending.remove(fault)
                self.fired.append(fault)
                return fault.kind
        return None
