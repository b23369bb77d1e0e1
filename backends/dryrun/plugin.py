"""Registers the ``dry-run`` backend."""

from __future__ import annotations

import numpy as np

from spm.backend import BackendPlugin
from spm.geometry import Pose
from spm.hookspecs import hookimpl
from spm.models import SetupSpec

from backends.dryrun.arm import DryRunArm
from backends.dryrun.clock import SimClock
from backends.dryrun.faults import FaultBook
from backends.dryrun.options import DryRunOptions


class DryRunBackend:
    name = "dry-run"
    capabilities = frozenset({"cartesian", "jaw", "stereo", "fault-injection", "simulated-time"})

    def __init__(self, setup: SetupSpec, options: DryRunOptions, seed: int | None):
        self.clock = SimClock()
        self.faults = FaultBook(options.faults)
        rng = np.random.default_rng(seed)
        self.arms = {
            name: DryRunArm(
                name,
                self.clock,
                self.faults,
                Pose.from_position(np.array(cfg.safe_pose.position_mm) / 1000.0),
                options.tracking_noise_mm / 1000.0,
                rng,
                options.control_period_s,
            )
            for name, cfg in setup.arms.items()
        }
        from backends.dryrun.camera import DryRunCamera  # OpenCV only when a backend is made

        self.cameras = {
            name: DryRunCamera(name, cfg, options.scene_distance_mm, self.clock, self.faults, int(rng.integers(2**31)))
            for name, cfg in setup.cameras.items()
        }

    def start(self) -> None:
        """Nothing to connect to."""

    def stop(self) -> None:
        """Nothing to disconnect."""


class DryRun(BackendPlugin):
    """Kinematic simulation in simulated time: no robot, no physics; the embedded default.

    Arms are PSM-like (outer yaw, outer pitch, insertion about an RCM; a jaw), start disabled and
    are homed to their safe pose. Faults are injected from ``setup.backends.dry-run.faults``.
    """

    name = "dry-run"
    summary = "kinematic PSM-like arms and a rendered stereo camera in simulated time, with fault injection"
    Options = DryRunOptions
    capabilities = DryRunBackend.capabilities

    def create(self, setup: SetupSpec, options: DryRunOptions, seed: int | None) -> DryRunBackend:
        return DryRunBackend(setup, options, seed)


@hookimpl
def spm_register_backends(register):
    register(DryRun())
