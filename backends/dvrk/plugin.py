"""Registers the ``dvrk`` backend and the ``spm dvrk-sim`` command.

Imports no ROS: rospy is imported when a backend starts or the simulator runs, so ``spm plugins``
and ``spm validate`` work on a machine without ROS.
"""

from __future__ import annotations

from spm.backend import BackendPlugin, Capability
from spm.hookspecs import hookimpl
from spm_builtins.backends.dvrk.options import DvrkOptions
from spm_builtins.backends.phantom.scene import SceneSpec

BASE_CAPABILITIES = frozenset({
    Capability.CARTESIAN, Capability.JAW, Capability.STEREO, Capability.CALIBRATION,
    Capability.GRASP_SENSING, Capability.SAFE_STOP_BRACKETING,
})
"""What every dVRK backend has; :meth:`~spm_builtins.backends.dvrk.backend.DvrkBackend.start` adds
``simulated-time`` when ROS uses it and ``simulator-truth`` when a live simulator publishes its truth."""


class Dvrk(BackendPlugin):
    """The da Vinci Research Kit (dVRK 2.x) over ROS 1 or ROS 2 with the CRTK conventions.

    Arms: ``measured_cp``/``operating_state``/... under each arm's namespace (``/PSM1`` for psm1);
    moves are streamed on ``servo_cp`` at the checked speed, then completed with ``move_cp`` and the
    busy protocol. Cameras: two ``sensor_msgs/Image`` topics (or OpenCV devices). Safety: refuses to
    start unless every arm is ENABLED and homed (or homes it with ``home: true``), a watchdog on
    ``measured_cp`` (50 ms), and after any fault only the safe stop. ``setup.scene`` is accepted, as
    ``spm dvrk-sim --scene`` serves it, and never used: the world is the robot's. It drives real
    hardware, also when the master it talks to is ``spm dvrk-sim``'s (it cannot tell them apart
    for sure): every surgeon hand-over waits for the operator unless ``spm run --yes``.
    """

    name = "dvrk"
    summary = "da Vinci Research Kit arms and stereo camera over ROS 1 or ROS 2 (CRTK topics); try it with spm dvrk-sim"
    Options = DvrkOptions
    Scene = SceneSpec
    capabilities = BASE_CAPABILITIES
    drives_hardware = True

    def create(self, setup, options: DvrkOptions, seed: int | None, scene: SceneSpec | None):
        """The backend for ``setup``; ``seed`` and ``scene`` are not used (the world is the robot's)."""
        from spm_builtins.backends.dvrk.backend import DvrkBackend

        return DvrkBackend(setup, options, seed)


@hookimpl
def spm_register_backends(register):
    register(Dvrk())


@hookimpl
def spm_register_commands(register):
    from spm_builtins.backends.dvrk.sim.command import DvrkSim

    register(DvrkSim())
