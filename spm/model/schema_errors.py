"""Pydantic validation errors as :class:`~spm.diagnostics.Diagnostic` s pointing at YAML lines."""

from __future__ import annotations

import types
from typing import Annotated, Any, Union, get_args, get_origin

from pydantic import BaseModel, PydanticUserError, ValidationError
from pydantic_core import ErrorDetails

from spm.diagnostics import Diagnostic, Mark, did_you_mean, format_loc
from spm.load.yamlio import locate, mark_of_node


def _strip(tp: Any) -> Any:
    while get_origin(tp) is Annotated:
        tp = get_args(tp)[0]
    return tp


def _child_type(tp: Any, part: str | int) -> Any:
    tp = _strip(tp)
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        for arg in get_args(tp):
            if arg is not type(None):
                found = _child_type(arg, part)
                if found is not None:
                    return found
        return None
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        field = tp.model_fields.get(str(part))
        return field.annotation if field else None
    if origin is dict:
        return get_args(tp)[1]
    if origin is list:
        return get_args(tp)[0]
    return None


def _fields_at(model: type[BaseModel], path: tuple) -> list[str]:
    tp: Any = model
    for part in path:
        tp = _child_type(tp, part)
        if tp is None:
            return []
    tp = _strip(tp)
    if get_origin(tp) in (Union, types.UnionType):
        tp = next((a for a in get_args(tp) if a is not type(None)), None)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return list(tp.model_fields)
    return []


def _message(err: ErrorDetails, model: type[BaseModel]) -> str:
    kind = err["type"]
    loc = tuple(err["loc"])
    value = err.get("input")
    if kind == "extra_forbidden":
        name = str(loc[-1])
        return f"unknown field '{name}'{did_you_mean(name, _fields_at(model, loc[:-1]))}"
    if kind == "missing":
        return f"missing required field '{loc[-1]}'"
    if kind == "string_pattern_mismatch":
        return f"{value!r} is not a valid id: use lowercase letters, digits and '_', starting with a letter"
    msg = err["msg"]
    if kind == "model_type":  # "... or instance of SubtaskSpec": the class is no concern of the YAML's
        msg = "Input should be a valid dictionary"
    if msg.startswith("Value error, "):
        return msg[len("Value error, ") :]
    if kind.endswith("_type") or kind in ("finite_number", "literal_error", "enum", "too_short", "too_long", "greater_than", "less_than", "greater_than_equal", "less_than_equal"):
        shown = repr(value)
        if len(shown) > 60:
            shown = shown[:57] + "..."
        return f"{msg}, got {shown}"
    return msg


def diagnostics_from(exc: ValidationError, model: type[BaseModel], node: Any, base_loc: tuple, where: Mark | None = None) -> list[Diagnostic]:
    """One diagnostic per pydantic error; ``node`` is the YAML value that was validated, and
    ``where`` its mark if it carries none itself (a scalar where a mapping belongs)."""
    out = []
    for err in exc.errors(include_url=False):
        loc = tuple(err["loc"])
        mark = locate(node, loc) if where is None or mark_of_node(node) is not None else where
        out.append(Diagnostic.at(mark, format_loc(base_loc + loc), _message(err, model)))
    return out


def validate_model(model: type[BaseModel], node: Any, base_loc: tuple, errors: list[Diagnostic], where: Mark | None = None) -> Any | None:
    """``model.model_validate(node)``, or None with the diagnostics appended to ``errors``
    (``where``: the node's mark if it is a scalar, which carries none).

    The model's validator is called directly: ``model_validate`` adds nothing here but a Python call,
    and this runs for every node of a workflow."""
    try:
        return model.__pydantic_validator__.validate_python(node)
    except ValidationError as exc:
        errors.extend(diagnostics_from(exc, model, node, base_loc, where))
        return None
    except PydanticUserError as exc:  # models are built on first use (defer_build): a model pydantic cannot build fails here, not at import
        mark = mark_of_node(node) or where
        errors.append(Diagnostic.at(mark, format_loc(base_loc), f"the model {model.__module__}.{model.__qualname__} that checks this cannot be built "
                                                                f"(a defect of the plugin that defines it, not of the workflow): {type(exc).__name__}: {exc}"))
        return None
