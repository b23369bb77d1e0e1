"""A faster ``__init__`` for frozen dataclasses built in large numbers.

CPython's frozen dataclass ``__init__`` stores each field with ``object.__setattr__(self, name,
value)``, which costs about three times a plain attribute store: for small value objects that
validation builds per planned step (poses, steps, arm states, primitive calls) this is a fair
part of the whole check. :func:`fast_init` gives such a class an ``__init__`` with the same
signature (names, order, defaults, default factories) that writes the fields straight into the
instance's ``__dict__``. Everything else stays the dataclass's: frozen (assignment still raises
``FrozenInstanceError``), ``__eq__``, ``__hash__``, ``__repr__``, ``dataclasses.replace``.
"""

from __future__ import annotations

import dataclasses
from typing import TypeVar

T = TypeVar("T", bound=type)

_MISSING = object()


def fast_init(cls: T) -> T:
    """Replace the ``__init__`` of the frozen dataclass ``cls`` (apply above ``@dataclass``)."""
    params = cls.__dataclass_params__
    fields = dataclasses.fields(cls)
    if not params.frozen or "__slots__" in cls.__dict__ or hasattr(cls, "__post_init__"):
        raise TypeError(f"fast_init is for frozen dataclasses without slots or __post_init__, not {cls.__name__}")
    if any(not f.init or f.kw_only for f in fields):
        raise TypeError(f"fast_init: {cls.__name__} has a field that is not a plain init argument")
    namespace: dict = {"_MISSING": _MISSING}
    args, body = [], ["    attrs = self.__dict__"]
    for f in fields:
        if f.default is not dataclasses.MISSING:
            namespace[f"_default_{f.name}"] = f.default
            args.append(f"{f.name}=_default_{f.name}")
        elif f.default_factory is not dataclasses.MISSING:
            namespace[f"_factory_{f.name}"] = f.default_factory
            args.append(f"{f.name}=_MISSING")
            body.append(f"    if {f.name} is _MISSING:\n        {f.name} = _factory_{f.name}()")
        else:
            args.append(f.name)
        body.append(f"    attrs[{f.name!r}] = {f.name}")
    source = f"def __init__(self, {', '.join(args)}):\n" + "\n".join(body) + "\n"
    exec(source, namespace)  # the way dataclasses itself builds __init__
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    init.__annotations__ = dict(cls.__init__.__annotations__)
    cls.__init__ = init
    return cls
