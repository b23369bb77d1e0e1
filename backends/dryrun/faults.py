"""Which injected fault fires on which command."""

from __future__ import annotations

from backends.dryrun.options import FaultSpec


class FaultBook:
    def __init__(self, faults: list[FaultSpec]):
        self.pending = list(faults)
        self.fired: list[FaultSpec] = []

    def take(self, arm: str | None = None, camera: str | None = None, index: int = 0) -> str | None:
        """The kind of the fault due on command ``index`` of this arm or camera, consumed; or None."""
        for fault in self.pending:
            device_matches = (arm is not None and fault.arm in (None, arm) and fault.kind != "camera_no_frame") or (
                camera is not None and fault.camera in (None, camera) and fault.kind == "camera_no_frame"
            )
            if device_matches and fault.at_command == index:
                self.pending.remove(fault)
                self.fired.append(fault)
                return fault.kind
        return None
