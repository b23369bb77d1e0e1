"""The fields' docstrings of a model as the descriptions of its JSON schema, read when a schema is made.

A field is documented by the string right below it, as everywhere in this project::

    class Retraction(StrictModel):
        pull_mm: Vec3
        \"\"\"Pull after grasping, base frame (mm).\"\"\"

pydantic's ``use_attribute_docstrings`` reads them when each model class is built, by finding and
tokenising the class's source: for the few hundred models ``spm validate`` imports (the plugins'
params among them) that is about a fifth of its start-up, for text only ``spm describe`` shows.
:func:`describe_fields`, a ``json_schema_extra`` hook (set on :class:`spm.model.workflow.StrictModel`),
puts the same text in the same place of the JSON schema when one is made instead.
"""

from __future__ import annotations

import ast
import functools
import inspect
import textwrap
from typing import Any


@functools.cache
def attribute_docstrings(cls: type) -> dict[str, str]:
    """``{field: docstring}`` of the annotated names in the body of ``cls`` itself, each
    followed by a string (cleaned as :func:`inspect.cleandoc` cleans a docstring)."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # built in code, or no source: nothing documented
        return {}
    tree = ast.parse(source)
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for stmt, after in zip(body, body[1:]):
        if (
            isinstance(stmt, ast.AnnAssign)
            and isinstance(stmt.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[stmt.target.id] = inspect.cleandoc(after.value.value)
    return docs


def _defining_class(cls: type, name: str) -> type | None:
    """The class in ``cls``'s MRO that annotates ``name`` last (its docstring is the field's)."""
    return next((klass for klass in cls.__mro__ if name in klass.__dict__.get("__annotations__", {})), None)


def describe_fields(schema: dict[str, Any], cls: type) -> None:
    """``json_schema_extra``: each property of ``schema`` (the JSON schema of the model ``cls``)
    without a description gets its field's docstring, as ``use_attribute_docstrings`` would."""
    fields = {(info.alias or name): name for name, info in getattr(cls, "model_fields", {}).items()}  # a property is named by its alias
    for key, prop in schema.get("properties", {}).items():
        name = fields.get(key, key)
        owner = _defining_class(cls, name)
        doc = attribute_docstrings(owner).get(name) if owner is not None else None
        if doc and "description" not in prop:
            prop["description"] = doc
