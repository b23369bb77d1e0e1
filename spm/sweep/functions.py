"""Named functions a SPEC calls: values derived from the sampled ones (``derive:``) and columns
measured on a finished run (``measure:``), registered through ``spm_register_sweep_functions``.

This module is a built-in plugin: it registers the generic ``shift`` and ``around`` derivations.
Scene-specific ones (the clicks from a phantom's true line, dissection errors against its ground
truth) live with the scene (:mod:`spm_builtins.backends.phantom.sweep`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

from pydantic import BaseModel, Field

from spm.hookspecs import hookimpl
from spm.model.workflow import StrictModel


class SweepFunction:
    """A derived value: ``derive(doc, params)`` returns ``{dotted path: value}`` to set in the
    sample's workflow document ``doc`` (plain data: read it, do not change it)."""

    role: ClassVar[str] = "derive"
    name: ClassVar[str]
    summary: ClassVar[str]
    Params: ClassVar[type[BaseModel]]

    def derive(self, doc: dict, params: Any) -> dict[str, Any]:  # pragma: no cover - abstract
        raise NotImplementedError

    def describe(self) -> dict:
        return {"kind": f"sweep function ({self.role})", "name": self.name, "summary": self.summary, "doc": (type(self).__doc__ or "").strip(), "params_schema": self.Params.model_json_schema()}


class SweepMeasure(SweepFunction):
    """Columns read off a run: ``start(engine, params)`` before it runs returns an engine listener
    (called with every event as it is recorded) or None; ``finish(state, engine, result, params)``
    after it returns ``{column: value}`` (numbers, strings, booleans, None, or lists of numbers)."""

    role: ClassVar[str] = "measure"

    def start(self, engine: Any, params: Any) -> Callable[[dict], None] | None:
        return None

    def finish(self, state: Any, engine: Any, result: Any, params: Any) -> dict[str, Any]:  # pragma: no cover - abstract
        raise NotImplementedError

    def derive(self, doc: dict, params: Any) -> dict[str, Any]:
        raise TypeError(f"{self.name} is a measure: list it under measure:, not derive:")


# ----------------------------------------------------------------------------- built-in


class ShiftParams(StrictModel):
    paths: list[str] = Field(min_length=1)
    """Dotted paths of numbers in the workflow (e.g. ``setup.scene.arms.psm1.position_mm.2``)."""
    value: float
    """Usually a sampled value: ``$distance_mm``."""
    reference: float = 0.0
    """Each number is shifted by ``value - reference`` (same unit as the numbers)."""


class Shift(SweepFunction):
    """Shift numbers of the workflow by ``value - reference``: the arm mounts move with the
    distance of the scene (``value: $distance_mm, reference: 350``)."""

    name = "shift"
    summary = "add value - reference to numbers of the workflow (e.g. move arm mounts with the scene's distance)"
    Params = ShiftParams

    def derive(self, doc: dict, params: ShiftParams) -> dict[str, Any]:
        from spm.sweep.variant import get_path

        delta = params.value - params.reference
        out = {}
        for path in params.paths:
            base = get_path(doc, path)
            if not isinstance(base, (int, float)) or isinstance(base, bool):
                raise ValueError(f"shift: {path} is {base!r}, not a number")
            out[path] = round(float(base) + delta, 6)
        return out


class AroundParams(StrictModel):
    path: str
    """Dotted path of a ``[low, high]`` range in the workflow (e.g. a ``depth_range_mm``)."""
    value: float
    below: float = Field(ge=0)
    above: float = Field(ge=0)


class Around(SweepFunction):
    """Set a ``[low, high]`` range to ``[value - below, value + above]``: the stereo search range
    around the scene's distance."""

    name = "around"
    summary = "set a [low, high] range to [value - below, value + above] (e.g. depth_range_mm around the distance)"
    Params = AroundParams

    def derive(self, doc: dict, params: AroundParams) -> dict[str, Any]:
        return {params.path: [round(params.value - params.below, 6), round(params.value + params.above, 6)]}


@hookimpl
def spm_register_sweep_functions(register):
    register(Shift())
    register(Around())
