"""Hook specifications: the contract between spm and its plugins.

A plugin is a module (or object) with functions marked ``@spm.hookimpl``; built-ins are loaded by
default, third-party plugins through the ``spm`` entry-point group of their distribution::

    [project.entry-points.spm]
    my_plugin = "my_package.plugin"

Every hook receives a ``register`` callable (a :class:`Register` of the hook's component type)
and calls it once per component it provides. pluggy calls the hooks, one plugin at a time in
pluggy's order (``tryfirst``/``trylast``, else the last registered first), so that each component
is known by the plugin that registered it; ``SPM_TRACE_HOOKS=1`` (or ``spm --trace-hooks``) prints
pluggy's trace of every call to stderr. A name may be registered by one plugin only: two plugins
registering the same name is an error naming both. Hooks must not import heavy optional dependencies at module import time (do it lazily in the
component), so that ``spm plugins`` and ``spm validate`` stay fast and work without them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, TypeVar

import pluggy

if TYPE_CHECKING:  # the component types, for type checkers only: importing them here would be slow
    from spm.backend import BackendPlugin
    from spm.cli.command import Command
    from spm.perception import PerceptionPlugin
    from spm.primitive import PrimitivePlugin
    from spm.subtask import SubtaskPlugin
    from spm.sweep.functions import SweepFunction

hookspec = pluggy.HookspecMarker("spm")
hookimpl = pluggy.HookimplMarker("spm")

Component = TypeVar("Component", contravariant=True)


class Register(Protocol[Component]):
    """The ``register`` callable a hook receives: ``register(component)`` adds one component, on
    behalf of the plugin whose hook is being called. Annotate a hook implementation's argument
    with it (``register: Register[SubtaskPlugin]``) and a type checker refuses a component of the
    wrong kind; at run time the registry refuses one without a ``name`` or ``summary``, a name
    registered twice, and a subtask whose state machine breaks the contract."""

    def __call__(self, component: Component, /) -> None: ...


@hookspec
def spm_register_subtasks(register: Register[SubtaskPlugin]) -> None:
    """Register subtask plugins.

    Call ``register(plugin)`` with an instance of :class:`spm.subtask.SubtaskPlugin` for each
    subtask type. ``plugin.name`` is the ``type:`` used in a workflow; ``plugin.Params`` is the
    pydantic model its ``params:`` are validated against (units in field names); its ``states`` and
    ``transitions`` declare its state machine, to which the engine adds the safe-stop and terminal
    states. It must plan what it can before the run (``static_plan``) so that a dry run checks it.
    """


@hookspec
def spm_register_primitives(register: Register[PrimitivePlugin]) -> None:
    """Register motion primitives.

    Call ``register(primitive)`` with an instance of :class:`spm.primitive.PrimitivePlugin`.
    ``primitive.name`` is the key used in a ``primitives:`` list; ``primitive.Params`` validates
    its params; ``primitive.plan`` must return a :class:`spm.plan.motion.MotionPlan` computed from the
    arm's state alone, without moving anything, so that it can be checked before execution.
    """


@hookspec
def spm_register_backends(register: Register[BackendPlugin]) -> None:
    """Register execution backends.

    Call ``register(backend)`` with an instance of :class:`spm.backend.BackendPlugin`.
    ``backend.name`` is the value of ``setup.backend`` (or ``spm run --backend``);
    ``backend.Options`` validates ``setup.backends.<name>`` and ``backend.Scene`` (None: no scene)
    ``setup.scene``; ``backend.capabilities`` are :class:`spm.backend.Capability` members;
    ``backend.drives_hardware`` (default True: a robot) makes every surgeon hand-over wait for the
    operator unless ``spm run --yes``. ``backend.create(setup, options, seed, scene)`` (the same
    arguments for every backend; ``scene`` None when ``Scene`` is) returns an object implementing
    the required protocol :class:`spm.backend.Backend` (arms, cameras, clock, capabilities, start,
    stop; CRTK names, SI units). Creating it must not move any arm.

    Optional protocols, checked with ``isinstance`` and each promised by a capability
    (:data:`spm.backend.PROTOCOL_OF`): :class:`~spm.backend.SafeStopBracketing` on each arm
    (``begin_safe_stop``/``end_safe_stop`` around the guarded arm's safe stop, for an arm that
    latches faults), :class:`~spm.backend.GraspSensing` on each jaw (``holding_lost``),
    :class:`~spm.backend.CalibrationSource` (``camera_calibration``, ``hand_eye``) and
    :class:`~spm.backend.SimulatorTruth` (``scene_depth_mm``) on the backend; on the plugin itself
    :class:`~spm.backend.OpensWindow` (``with_window``: ``spm run --gui``) and
    :class:`~spm.backend.DrawsToolMarker` (``with_tool_marker``: ``spm calibrate
    collect-hand-eye``). :mod:`spm.testing.backend_conformance` checks a plugin against all of it.
    """


@hookspec
def spm_register_perception(register: Register[PerceptionPlugin]) -> None:
    """Register perception components.

    Call ``register(component)`` with an instance of :class:`spm.perception.PerceptionPlugin`.
    ``component.name`` is how subtasks and the CLI refer to it; ``component.Params`` validates its
    parameters. Its results carry a confidence in [0, 1]; a result below the caller's threshold is
    a refusal with a reason, never a guess.
    """


@hookspec
def spm_register_commands(register: Register[Command]) -> None:
    """Register command-line commands.

    Call ``register(command)`` with an instance of :class:`spm.cli.command.Command`:
    ``command.name`` becomes ``spm NAME``; ``add_arguments(parser)`` declares its arguments on an
    ``argparse`` parser; ``run(args)`` returns the exit code (0 success; 2 bad input, printed as a
    clear message, never a traceback: raise :class:`spm.cli.common.UsageError`). A command may not
    reuse a built-in name (``validate``, ``plugins``, ``describe``, ``run``, ``disparity``).
    """


@hookspec
def spm_register_sweep_functions(register: Register[SweepFunction]) -> None:
    """Register the named functions an evaluation campaign (``spm sweep``) calls.

    Call ``register(function)`` with an instance of :class:`spm.sweep.functions.SweepFunction`
    (a value derived from the sampled ones, in a SPEC's ``derive:`` list: the clicks from the
    scene's true line plus noise, the arm mounts from the distance) or of
    :class:`spm.sweep.functions.SweepMeasure` (columns read off a finished run, in a SPEC's
    ``measure:`` list: dissection errors against the simulator's ground truth). ``name`` is how a
    SPEC calls it; ``Params`` (a pydantic model, units in field names) validates its ``with:``
    mapping, in which ``$name`` stands for a sampled value. A ``SweepFunction.derive(doc,
    params)`` gets the sample's workflow document (plain data, not to be changed) and returns
    ``{dotted path: value}`` to set in it; a ``SweepMeasure`` gets ``start(engine, params)``
    before the run (returning an engine listener or None) and ``finish(state, engine, result,
    params)`` after it, returning ``{column: number, string, bool or list of numbers}``. Both run
    in the worker process (a pool process or a Ray task): they must be importable there and
    deterministic given their inputs, so that a sample's id names one result.
    """
