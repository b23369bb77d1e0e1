"""YAML reading that keeps where every value came from.

PyYAML traps avoided here:

- duplicate keys are reported (PyYAML keeps the last silently);
- only ``true``/``false`` are booleans: YAML 1.1's ``on``/``off``/``yes``/``no`` stay strings;
- every mapping key, mapping value and list item keeps its :class:`~spm.diagnostics.Mark`.

The C parser (libyaml) is used when PyYAML was built with it, for speed.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any

import yaml

from spm.diagnostics import Diagnostic, Mark, format_loc

try:
    from yaml._yaml import CParser as _Parser
except ImportError:  # pragma: no cover - PyYAML built without libyaml
    _Parser = None


class _Resolver(yaml.resolver.BaseResolver):
    """The YAML 1.1 resolver without its extended booleans, sexagesimals and ``=`` values."""


_BOOL = re.compile(r"^(?:true|false)$")
_INT = re.compile(r"^(?:[-+]?(?:0|[1-9][0-9_]*)|0x[0-9a-fA-F_]+)$")
_FLOAT = re.compile(
    r"^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?"
    r"|[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)"
    r"|\.[0-9_]+(?:[eE][-+]?[0-9]+)?"
    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
)
_NULL = re.compile(r"^(?:~|null|Null|NULL|)$")
def _fast_resolve(self, kind, value, implicit):
    """Scalars are resolved for every value parsed: skip PyYAML's generic path machinery."""
    if kind is yaml.ScalarNode:
        if implicit[0]:
            for tag, regexp in self.yaml_implicit_resolvers.get(value[:1] if value else "", ()):
                if regexp.match(value):
                    return tag
        return self.DEFAULT_SCALAR_TAG
    return yaml.resolver.BaseResolver.resolve(self, kind, value, implicit)


_Resolver.resolve = _fast_resolve
_Resolver.add_implicit_resolver("tag:yaml.org,2002:bool", _BOOL, list("tf"))
_Resolver.add_implicit_resolver("tag:yaml.org,2002:int", _INT, list("-+0123456789"))
_Resolver.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789."))
_Resolver.add_implicit_resolver("tag:yaml.org,2002:null", _NULL, ["~", "n", "N", ""])


if _Parser is not None:

    class _Loader(_Parser, yaml.constructor.SafeConstructor, _Resolver):  # type: ignore[misc, valid-type]
        def __init__(self, stream: str):
            _Parser.__init__(self, stream)
            yaml.constructor.SafeConstructor.__init__(self)
            _Resolver.__init__(self)

else:  # pragma: no cover - PyYAML without libyaml

    class _Loader(  # type: ignore[no-redef]
        yaml.reader.Reader,
        yaml.scanner.Scanner,
        yaml.parser.Parser,
        yaml.composer.Composer,
        yaml.constructor.SafeConstructor,
        _Resolver,
    ):
        def __init__(self, stream: str):
            yaml.reader.Reader.__init__(self, stream)
            yaml.scanner.Scanner.__init__(self)
            yaml.parser.Parser.__init__(self)
            yaml.composer.Composer.__init__(self)
            yaml.constructor.SafeConstructor.__init__(self)
            _Resolver.__init__(self)


COLUMN_BITS = 20
"""A packed mark is ``line << COLUMN_BITS | column`` (both 1-based): a plain int, which costs the
garbage collector nothing, unlike a tuple or an object per key."""


COLUMN_MASK = (1 << COLUMN_BITS) - 1
"""The column part of a packed mark (``packed & COLUMN_MASK``); columns are at most this."""
_new_mark = tuple.__new__
"""``_new_mark(Mark, (file, line, column))``: a :class:`Mark` without the Python-level ``__new__``."""


GENERATED = Mark("<generated>", 0, 0)
"""The mark of a container built in code, not read from a file."""


def pack_mark(line: int, column: int) -> int:
    """The packed form of a 1-based ``line`` and ``column`` (``column`` below ``2**COLUMN_BITS``)."""
    return line << COLUMN_BITS | column


def _as_mark(raw: Any, container: "MarkedDict | MarkedList") -> Mark:
    """Marks are kept raw until asked for (converting all of them is slow): a packed int from
    :mod:`spm.yamlblock` (a column alone, below ``2**COLUMN_BITS``, is on the container's own
    line: the marks inside a flow collection), PyYAML's own 0-based mark from libyaml, or already
    a :class:`Mark`; None is the container's own mark."""
    if type(raw) is int:
        if raw <= COLUMN_MASK:
            raw |= container._at & ~COLUMN_MASK
        return _new_mark(Mark, (container._file, raw >> COLUMN_BITS, raw & COLUMN_MASK))
    if raw is None:
        return container.mark
    if type(raw) is Mark:
        return raw
    return Mark(container._file, raw.line + 1, raw.column + 1)


class MarkedDict(dict):
    """A dict that knows the :class:`Mark` of itself, of each key and of each value.

    Its own mark is kept packed (``_file`` and ``_at``, see :func:`pack_mark`) and made a
    :class:`Mark` only when asked for: a workflow has tens of thousands of containers, and
    validation asks for few of their marks."""

    __slots__ = ("_file", "_at", "key_marks", "value_marks")
    key_marks: dict[str, Mark]
    value_marks: dict[str, Mark]

    def __init__(self, mark: Mark | None = None):
        super().__init__()
        self.mark = mark or GENERATED
        self.key_marks = {}
        self.value_marks = {}

    @property
    def mark(self) -> Mark:
        at = self._at
        if type(at) is not int:
            return at  # a Mark whose column does not fit in a packed one
        return _new_mark(Mark, (self._file, at >> COLUMN_BITS, at & COLUMN_MASK))

    @mark.setter
    def mark(self, mark: Mark) -> None:
        self._file = mark.file
        self._at = mark.line << COLUMN_BITS | mark.column if mark.column <= COLUMN_MASK else mark

    def mark_of(self, key: Any) -> Mark:
        return _as_mark(self.value_marks.get(key), self)

    def key_mark_of(self, key: Any) -> Mark:
        return _as_mark(self.key_marks.get(key), self)

    def __deepcopy__(self, memo: dict) -> "MarkedDict":
        new = MarkedDict(mark=self.mark)
        for k, v in self.items():
            new[k] = copy.deepcopy(v, memo)
        new.key_marks = dict(self.key_marks)
        new.value_marks = dict(self.value_marks)
        return new


class MarkedList(list):
    """A list that knows the :class:`Mark` of itself and of each item (its own kept packed, as
    :class:`MarkedDict` keeps its own)."""

    __slots__ = ("_file", "_at", "item_marks")
    item_marks: list[Mark]

    def __init__(self, *args: Any, mark: Mark | None = None):
        super().__init__(*args)
        self.mark = mark or GENERATED
        self.item_marks = []

    mark = MarkedDict.mark

    def mark_of(self, index: int) -> Mark:
        if 0 <= index < len(self.item_marks):
            return _as_mark(self.item_marks[index], self)
        return self.mark

    def __deepcopy__(self, memo: dict) -> "MarkedList":
        new = MarkedList((copy.deepcopy(v, memo) for v in self), mark=self.mark)
        new.item_marks = list(self.item_marks)
        return new


def mark_of_node(node: Any) -> Mark | None:
    """The mark a parsed value carries, if it is a marked container."""
    return getattr(node, "mark", None)


def locate(root: Any, path: tuple[str | int, ...]) -> Mark:
    """The mark of the deepest node along ``path`` that exists under ``root``.

    Used to point a pydantic error (whose ``loc`` is such a path) at a file and line.
    """
    node = root
    mark = mark_of_node(root) or Mark("<unknown>", 0, 0)
    for part in path:
        if isinstance(node, MarkedDict) and part in node:
            mark = node.mark_of(part)
            node = node[part]
        elif isinstance(node, MarkedDict) and isinstance(part, str) and part in node.key_marks:
            mark = node.key_mark_of(part)
            break
        elif isinstance(node, MarkedList) and isinstance(part, int) and 0 <= part < len(node):
            mark = node.mark_of(part)
            node = node[part]
        else:
            break
    return mark


_STR, _INT, _FLT = "tag:yaml.org,2002:str", "tag:yaml.org,2002:int", "tag:yaml.org,2002:float"
_BOOL, _NUL = "tag:yaml.org,2002:bool", "tag:yaml.org,2002:null"
_CORE_TAGS = frozenset((_STR, _INT, _FLT, _BOOL, _NUL))


def construct_core(tag: str, value: str) -> Any:
    """The value of a scalar whose tag is one of the core schema's (str, int, float, bool, null)."""
    if tag == _STR:
        return value
    if tag == _INT:
        return int(value.replace("_", ""), 0)
    if tag == _FLT:
        low = value.lower()
        if low in (".inf", "+.inf"):
            return float("inf")
        if low == "-.inf":
            return float("-inf")
        if low == ".nan":
            return float("nan")
        return float(value.replace("_", ""))
    if tag == _BOOL:
        return value == "true"
    return None


RESOLVED_FIRST = frozenset(first for first in _Resolver.yaml_implicit_resolvers if first)
"""The first characters of the plain scalars that may be something else than a string
(``true``, ``null``, ``~``, numbers): any other plain scalar is its text."""


def resolve_plain(value: str) -> Any:
    """The value of a plain (unquoted) scalar under this loader's rules, e.g. ``3``, ``true``,
    ``~``; ``on`` and ``yes`` stay strings. The same as libyaml's path through :class:`_Resolver`."""
    for tag, regexp in _Resolver.yaml_implicit_resolvers.get(value[:1], ()):
        if regexp.match(value):
            return construct_core(tag, value)
    return value


def _mark(file: str, node: yaml.Node) -> Mark:
    return Mark(file, node.start_mark.line + 1, node.start_mark.column + 1)


class _Converter:
    """Turns a composed YAML node tree into Marked containers, collecting duplicate keys."""

    def __init__(self, file: str, loader: _Loader):
        self.file = file
        self.loader = loader
        self.errors: list[Diagnostic] = []

    def convert(self, node: yaml.Node, path: tuple) -> Any:
        if isinstance(node, yaml.ScalarNode):
            return self._scalar(node)
        if isinstance(node, yaml.MappingNode):
            return self._mapping(node, path)
        if isinstance(node, yaml.SequenceNode):
            out = MarkedList(mark=_mark(self.file, node))
            for i, item in enumerate(node.value):
                out.append(self.convert(item, path + (i,)))
                out.item_marks.append(item.start_mark)
            return out
        return self.loader.construct_object(node, deep=True)  # pragma: no cover - no other node kinds

    def _scalar(self, node: yaml.ScalarNode) -> Any:
        """The core-schema scalars directly (fast); any other tag through PyYAML's constructor."""
        tag, value = node.tag, node.value
        if tag in _CORE_TAGS:
            return construct_core(tag, value)
        return self.loader.construct_object(node, deep=True)

    def _mapping(self, node: yaml.MappingNode, path: tuple) -> MarkedDict:
        out = MarkedDict(mark=_mark(self.file, node))
        for key_node, value_node in node.value:
            if isinstance(key_node, (yaml.MappingNode, yaml.SequenceNode)):
                self.errors.append(
                    Diagnostic.at(_mark(self.file, key_node), format_loc(path), "a key must be a plain value")
                )
                continue
            key = self._scalar(key_node)
            if key == "<<" and key_node.tag == "tag:yaml.org,2002:merge":
                self.errors.append(
                    Diagnostic.at(_mark(self.file, key_node), format_loc(path), "merge keys (<<) are not supported")
                )
                continue
            if key in out:
                first = out.key_mark_of(key)
                key_mark = _mark(self.file, key_node)
                self.errors.append(
                    Diagnostic.at(
                        key_mark,
                        format_loc(path + (key,)),
                        f"duplicate key '{key}' (first defined at line {first.line})",
                    )
                )
                continue
            out[key] = self.convert(value_node, path + (key,))
            out.key_marks[key] = key_node.start_mark
            out.value_marks[key] = value_node.start_mark
        return out


def parse_yaml(text: str, file: str) -> tuple[Any, list[Diagnostic]]:
    """Parse one YAML document. Returns ``(value, diagnostics)``; value is None on a syntax error.

    Block-style YAML as workflows are written is read by :mod:`spm.yamlblock` (same values and
    marks, several times faster); whatever it declines, errors included, is read here by libyaml.
    """
    from spm.yamlblock import parse_block

    value = parse_block(text, file)
    if value is not None:
        return value, []
    return _parse_with_libyaml(text, file)


def _parse_with_libyaml(text: str, file: str) -> tuple[Any, list[Diagnostic]]:
    """:func:`parse_yaml` through libyaml's node tree: any YAML, every error reported."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = Mark(file, mark.line + 1, mark.column + 1) if mark else Mark(file, 1, 1)
        problem = exc.problem or "invalid YAML"
        if exc.context:
            problem = f"{exc.context}: {problem}"
        return None, [Diagnostic.at(where, "", f"YAML syntax error: {problem}")]
    except yaml.YAMLError as exc:
        return None, [Diagnostic.at(Mark(file, 1, 1), "", f"YAML error: {exc}")]
    finally:
        loader.dispose()
    if node is None:
        return None, [Diagnostic.at(Mark(file, 1, 1), "", "the file is empty")]
    converter = _Converter(file, loader)
    try:
        value = converter.convert(node, ())
    except yaml.constructor.ConstructorError as exc:
        mark = exc.problem_mark
        where = Mark(file, mark.line + 1, mark.column + 1) if mark else Mark(file, 1, 1)
        return None, [Diagnostic.at(where, "", f"YAML error: {exc.problem}")]
    return value, converter.errors


def read_yaml_file(path: Path, display: str | None = None) -> tuple[Any, list[Diagnostic]]:
    """Read and parse ``path``; ``display`` is the file name used in diagnostics."""
    name = display or str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, [Diagnostic.at(Mark(name, 0, 0), "", "no such file")]
    except IsADirectoryError:
        return None, [Diagnostic.at(Mark(name, 0, 0), "", "is a directory, not a YAML file")]
    except (OSError, UnicodeDecodeError) as exc:
        return None, [Diagnostic.at(Mark(name, 0, 0), "", f"cannot read: {exc}")]
    return parse_yaml(text, name)
