"""Which subtask param each param of a primitive call came from, so that a problem points at it.

A subtask plugin builds its primitive calls from its own params, e.g.
``ctx.call("move_to", "approach", position_mm=approach, speed_mm_s=p.speed_mm_s,
from_param={"position_mm": "grasp_point_mm"})``. Each call keeps its *origins*, pairs
``(primitive field, subtask param)``, and ``spm validate`` reports a problem of the call (a speed
over the arm's limit, a position outside its workspace, a value the primitive refuses) at the line
and column where that subtask param is written.

A field the plugin does not name is matched by value: it comes from the subtask param of the same
name if that has the same value (``speed_mm_s=p.speed_mm_s``), or else from the only subtask param
in the same unit with that value (``angle_deg=p.open_jaw_deg``; the unit is the name's suffix,
``_deg``, ``_mm_s``...). So a plugin names only what it computes.

Which field a problem is about follows from its kind (:class:`spm.plan.motion.Violation`): a speed,
a jaw speed or a move too slow to finish in time are about the call's speed fields; a position,
the wrist, a jaw angle or a hold about the others, the one named after the quantity first.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from pydantic import BaseModel

from spm.plan.motion import RATE_KINDS

Origins = tuple[tuple[str, str], ...]
"""``((primitive field, subtask param), ...)``, as a plugin named them."""

FromParam = str | Mapping[str, str] | None
"""What ``PlanContext.call(..., from_param=...)`` takes: one subtask param that every field of the
call comes from, a mapping ``{primitive field: subtask param}``, or None (match by value only)."""

UNITS = ("_mm_s", "_deg_s", "_rad_s", "_m_s", "_px", "_mm", "_deg", "_rad", "_s", "_m")
"""The unit suffixes of param names, the longer of two that end alike first."""

_HINTS = {"wrist": "axis", "jaw_angle": "angle", "hold": "duration"}
"""The word in the name of the field that sets the quantity a violation of this kind is about."""


def declared_origins(from_param: FromParam, given: Iterable[str], primitive: type[BaseModel], subtask: type[BaseModel]) -> Origins:
    """The origins named by ``from_param`` (``given``: the fields the call passes), checked:
    a ``ValueError`` says which name is neither a field of the ``primitive`` nor a param of the
    ``subtask`` (their params models)."""
    if from_param is None:
        return ()
    pairs = [(field, from_param) for field in given] if isinstance(from_param, str) else list(from_param.items())
    for field, param in pairs:
        if field not in primitive.model_fields:
            raise ValueError(f"from_param names {field!r}, which is not a param of the primitive (its params: {', '.join(primitive.model_fields)})")
        if param not in subtask.model_fields:
            raise ValueError(f"from_param names {param!r}, which is not a param of the subtask (its params: {', '.join(subtask.model_fields)})")
    return tuple(pairs)


def _plain(value: Any) -> Any:
    """``value`` in a form that compares equal for equal params: numbers as floats, sequences
    (lists, tuples, numpy arrays) as tuples, booleans kept apart from numbers; None for anything
    that is never matched (None itself included)."""
    if isinstance(value, bool):
        return ("bool", value)
    if isinstance(value, (int, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, str):
        return ("str", value)
    if hasattr(value, "tolist"):  # a numpy array or scalar
        return _plain(value.tolist())
    if isinstance(value, (list, tuple)):
        items = tuple(_plain(v) for v in value)
        return None if any(v is None for v in items) else items
    return None


def unit_of(name: str) -> str:
    """The unit a param's name ends in (``speed_mm_s``: ``_mm_s``), "" if none."""
    return next((unit for unit in UNITS if name.endswith(unit)), "")


def matching_param(field: str, value: Any, subtask_params: BaseModel) -> str | None:
    """The subtask param that ``value``, passed as the primitive's ``field``, comes from: the
    param named ``field`` if it has that value, else the only param in the same unit with that
    value (None if none or several have it)."""
    wanted = _plain(value)
    if wanted is None:
        return None
    names = type(subtask_params).model_fields
    if field in names and _plain(getattr(subtask_params, field)) == wanted:
        return field
    unit = unit_of(field)
    same = [name for name in names if unit_of(name) == unit and _plain(getattr(subtask_params, name)) == wanted]
    return same[0] if len(same) == 1 else None


def origin_of(field: str, origins: Origins, value: Any, subtask_params: BaseModel) -> str | None:
    """The subtask param the primitive's ``field`` (of ``value``) came from: as named in
    ``origins``, else as :func:`matching_param` finds it."""
    for named, param in origins:
        if named == field:
            return param
    return matching_param(field, value, subtask_params)


def fields_for(kind: str | None, fields: Sequence[str]) -> list[str]:
    """The primitive ``fields`` that may set the quantity a violation of ``kind`` is about, the
    likeliest first: the speed fields for a speed, a jaw speed or a time limit; otherwise the other
    fields, the one named after the quantity first (``tool_axis`` for the wrist, ``angle_deg`` for
    a jaw angle, ``duration_s`` for a hold). Every field, in order, for an unknown kind."""
    if kind is None:
        return list(fields)
    speeds = [f for f in fields if "speed" in f]
    if kind in RATE_KINDS:
        return speeds
    rest = [f for f in fields if f not in speeds]
    hint = _HINTS.get(kind)
    return sorted(rest, key=lambda f: hint is None or hint not in f)  # stable: the hinted field first
