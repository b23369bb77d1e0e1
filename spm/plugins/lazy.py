"""Modules imported when first used: ``cv2 = lazy_import("cv2")`` at the top of a module.

``spm validate`` imports every plugin (their params models are what it checks), and with them the
modules their run-time code needs, OpenCV above all (about 150 ms and 20 MiB that validation never
uses). A module that names it with :func:`lazy_import` imports it on the first attribute access
instead: ``cv2.imread(...)`` works as after ``import cv2``.

Not :class:`importlib.util.LazyLoader`: it puts the unloaded module in :data:`sys.modules`, and
:func:`inspect.getmodule`, which pydantic calls for every model class it builds (to read the
fields' docstrings), asks every module there for its ``__file__``, which loads it. The stand-in
here stays out of :data:`sys.modules` until the module is really imported.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any


class LazyModule:
    """Stands in for the module ``name`` until an attribute is asked for; then imports it and
    keeps each attribute asked for (the next access is a plain attribute read)."""

    def __init__(self, name: str):
        self.__name = name
        self.__module: ModuleType | None = None

    def __getattr__(self, attribute: str) -> Any:
        if self.__module is None:
            self.__module = importlib.import_module(self.__name)
        value = getattr(self.__module, attribute)
        setattr(self, attribute, value)
        return value

    def __repr__(self) -> str:
        state = "imported" if self.__module is not None else "not imported yet"
        return f"<lazy module {self.__name!r}, {state}>"


def lazy_import(name: str) -> Any:
    """A stand-in for the module ``name`` that imports it on first use (see :class:`LazyModule`)."""
    return LazyModule(name)
