"""YAML reading that keeps where every value came from, on libyaml (PyYAML's C parser).

libyaml parses the text into events; :class:`_Builder` turns them into values, each mapping key,
mapping value and list item keeping its :class:`~spm.diagnostics.Mark`. The rules, stricter than
PyYAML's:

- only ``true``/``false`` are booleans: YAML 1.1's ``on``/``off``/``yes``/``no`` stay strings;
- duplicate keys are reported (PyYAML keeps the last silently), the first is kept;
- only the core tags are read (``!!str``, ``!!int``, ``!!float``, ``!!bool``, ``!!null``,
  ``!!map``, ``!!seq``), and a tagged value must be what its tag says (``!!int forty`` is an
  error); no other tag builds anything;
- what a document may cost is bounded: values produced by aliases (:data:`MAX_ALIAS_VALUES`),
  nesting (:data:`MAX_DEPTH`) and the length of one scalar (:data:`MAX_SCALAR_CHARS`);
- control characters are refused as libyaml refuses them, escaped ones in quoted strings too;
- every error is placed at a real line and column of the file (1-based).
"""

from __future__ import annotations

import copy
import functools
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import yaml
from yaml._yaml import CParser

from spm.diagnostics import Diagnostic, Mark, format_loc

MAX_ALIAS_VALUES = 100_000
"""At most this many values may be produced by aliases (``*name``) in one document, in all: an
alias copies what its anchor holds, so a few lines could otherwise expand to billions."""

MAX_DEPTH = 100
"""At most this many nested collections (a workflow needs about ten)."""

MAX_SCALAR_CHARS = 100_000
"""At most this many characters in one scalar (a name, an id, a number, a string)."""

MAX_FILE_BYTES = 64 << 20
"""At most this many bytes in one file (64 MiB: a workflow of 10,000 subtasks is about 3.5 MB)."""

GENERATED = Mark("<generated>", 0, 0)
"""The mark of a container built in code, not read from a file."""


_as_mark = functools.partial(tuple.__new__, Mark)
"""``_as_mark((file, line, column))``: the :class:`Mark` of a stored mark."""

_plain_mark = cast("Callable[[Mark | tuple[str, int, int]], tuple[str, int, int]]", tuple)
"""``tuple``, typed: a :class:`Mark` as the plain ``(file, line, column)`` the containers store."""


class MarkedDict(dict):
    """A dict that knows the :class:`Mark` of itself, of each key and of each value.

    The marks are kept as plain tuples ``(file, line, column)``, which the garbage collector
    stops tracking (it never does for a tuple subclass such as :class:`Mark`: a workflow has tens
    of thousands of marks, and every full collection would walk them), and handed out as a
    :class:`Mark`. A key's two marks are one tuple ``(file, line, column, file, line, column)``:
    one object per key rather than three, so that reading a long workflow triggers fewer
    collections."""

    __slots__ = ("_mark", "_marks")
    _mark: tuple[str, int, int]
    _marks: dict[Any, tuple[str, int, int, str, int, int]]
    """Each key's key mark followed by its value mark."""

    def __init__(self, mark: Mark | tuple[str, int, int] | None = None):
        super().__init__()
        self._mark = _plain_mark(mark or GENERATED)
        self._marks = {}

    @property
    def mark(self) -> Mark:
        """Where the mapping itself is written."""
        return _as_mark(self._mark)

    def mark_of(self, key: Any) -> Mark:
        """Where the value of ``key`` is written (the mapping itself if it has no such key)."""
        marks = self._marks.get(key)
        return _as_mark(marks[3:] if marks is not None else self._mark)

    def key_mark_of(self, key: Any) -> Mark:
        """Where ``key`` itself is written (the mapping itself if it has no such key)."""
        marks = self._marks.get(key)
        return _as_mark(marks[:3] if marks is not None else self._mark)

    def has_marks(self, key: Any) -> bool:
        """Whether ``key`` was written (it has marks of its own)."""
        return key in self._marks

    def set(self, key: Any, value: Any, key_mark: Mark, value_mark: Mark) -> None:
        """``self[key] = value``, ``key`` written at ``key_mark`` and the value at ``value_mark``."""
        self[key] = value
        self.set_marks(key, key_mark, value_mark)

    def set_marks(self, key: Any, key_mark: Mark, value_mark: Mark) -> None:
        """Where ``key`` (already in the mapping) and its value are written."""
        self._marks[key] = (*key_mark, *value_mark)

    def __copy__(self) -> MarkedDict:
        new = type(self).__new__(type(self))
        dict.update(new, self)
        new._mark, new._marks = self._mark, dict(self._marks)
        return new

    def __deepcopy__(self, memo: dict) -> MarkedDict:
        new = MarkedDict()
        for k, v in self.items():
            new[k] = copy.deepcopy(v, memo)
        new._mark, new._marks = self._mark, dict(self._marks)
        return new


class MarkedList(list):
    """A list that knows the :class:`Mark` of itself and of each item (kept as
    :class:`MarkedDict` keeps them). The reader stores a list's item marks as a tuple once the
    list is complete (the collector stops tracking a tuple of plain tuples, never a list); adding
    an item turns them back into a list."""

    __slots__ = ("_mark", "_item_marks")
    _mark: tuple[str, int, int]
    _item_marks: list[tuple[str, int, int]] | tuple[tuple[str, int, int], ...]

    def __init__(self, *args: Any, mark: Mark | tuple[str, int, int] | None = None):
        super().__init__(*args)
        self._mark = _plain_mark(mark or GENERATED)
        self._item_marks = []

    @property
    def mark(self) -> Mark:
        """Where the list itself is written."""
        return _as_mark(self._mark)

    def mark_of(self, index: int) -> Mark:
        """Where item ``index`` is written (the list itself if it has no such item)."""
        if 0 <= index < len(self._item_marks):
            return _as_mark(self._item_marks[index])
        return _as_mark(self._mark)

    def add(self, value: Any, mark: Mark) -> None:
        """Append ``value``, written at ``mark``."""
        self.append(value)
        marks = self._item_marks
        if isinstance(marks, tuple):
            self._item_marks = marks = list(marks)
        marks.append(_plain_mark(mark))

    def __copy__(self) -> MarkedList:
        new = MarkedList(self)
        new._mark, new._item_marks = self._mark, list(self._item_marks)
        return new

    def __deepcopy__(self, memo: dict) -> MarkedList:
        new = MarkedList(copy.deepcopy(v, memo) for v in self)
        new._mark, new._item_marks = self._mark, list(self._item_marks)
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
        elif isinstance(node, MarkedDict) and isinstance(part, str) and node.has_marks(part):
            mark = node.key_mark_of(part)
            break
        elif isinstance(node, MarkedList) and isinstance(part, int) and 0 <= part < len(node):
            mark = node.mark_of(part)
            node = node[part]
        else:
            break
    return mark


# ------------------------------------------------------------------------------ scalars
_TAG = "tag:yaml.org,2002:"
_STR, _INT, _FLOAT, _BOOL, _NULL = (_TAG + name for name in ("str", "int", "float", "bool", "null"))
_MAP, _SEQ = _TAG + "map", _TAG + "seq"

_INT_RE = re.compile(r"[-+]?(?:0|[1-9][0-9_]*)|0x_*[0-9a-fA-F][0-9a-fA-F_]*")
_FLOAT_RE = re.compile(
    r"[-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?"
    r"|[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+"
    r"|[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?"
    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN)"
)
_NULLS = frozenset(("", "~", "null", "Null", "NULL"))
_MAYBE_NUMBER = frozenset("-+0123456789.")
"""The first characters of a plain scalar that may be a number; any other is a string, a bool or null."""

_CONTROL = re.compile("[^\t\n\r\x20-\x7e\x85\xa0-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
"""The characters libyaml refuses in a YAML stream (controls, surrogates, U+FFFE and U+FFFF)."""


class _ScalarError(ValueError):
    """A scalar that is not what its tag says."""


def _integer(text: str) -> int:
    """The value of an integer scalar (``text`` matches :data:`_INT_RE`)."""
    digits = text.replace("_", "")
    try:
        return int(digits, 16) if digits.startswith("0x") else int(digits)
    except ValueError:  # more digits than Python converts (sys.get_int_max_str_digits)
        raise _ScalarError(f"an integer of {len(digits.lstrip('+-'))} digits is too long (at most {sys.get_int_max_str_digits():,})") from None


def _float(text: str) -> float:
    """The value of a float scalar (``text`` matches :data:`_FLOAT_RE`)."""
    low = text.lower()
    if low.endswith(".inf"):
        return float("-inf") if low.startswith("-") else float("inf")
    if low == ".nan":
        return float("nan")
    return float(text.replace("_", ""))


def _plain(text: str) -> Any:
    """The value of a plain (unquoted, untagged) scalar: ``3``, ``-2.5``, ``true``, ``~``, else the text."""
    if text and text[0] in _MAYBE_NUMBER:
        if _INT_RE.fullmatch(text):
            return _integer(text)
        if _FLOAT_RE.fullmatch(text):
            return _float(text)
        return text
    if text in _NULLS:
        return None
    if text == "true":
        return True
    if text == "false":
        return False
    return text


def shown_tag(tag: str) -> str:
    """``tag:yaml.org,2002:int`` as written, ``!!int``; other tags as they are."""
    return "!!" + tag[len(_TAG) :] if tag.startswith(_TAG) else tag


def _tagged(tag: str, text: str) -> Any:
    """The value of a scalar written with an explicit ``tag``; :class:`_ScalarError` if it is not one."""
    if tag == _STR or tag == "!":
        return text
    if tag == _INT:
        if not _INT_RE.fullmatch(text):
            raise _ScalarError(f"{text!r} is not an integer (tag !!int)")
        return _integer(text)
    if tag == _FLOAT:
        if _FLOAT_RE.fullmatch(text):
            return _float(text)
        if _INT_RE.fullmatch(text):
            return float(_integer(text))
        raise _ScalarError(f"{text!r} is not a number (tag !!float)")
    if tag == _BOOL:
        if text not in ("true", "false"):
            raise _ScalarError(f"{text!r} is not a boolean (tag !!bool): write true or false")
        return text == "true"
    if tag == _NULL:
        if text not in _NULLS:
            raise _ScalarError(f"{text!r} is not null (tag !!null)")
        return None
    raise _ScalarError(f"unsupported tag '{shown_tag(tag)}': a workflow holds plain values, lists and mappings")


# ------------------------------------------------------------------------------ the builder
class _Stop(Exception):
    """Reading stops: a bound is exceeded (the error is already recorded)."""


class _Frame:
    """A mapping or list being built: its value, its size so far (values inside it, itself
    included), its anchor, and in a mapping the key waiting for its value."""

    __slots__ = ("value", "is_map", "size", "anchor", "key", "key_mark", "has_key")

    def __init__(self, value: MarkedDict | MarkedList, is_map: bool, anchor: str | None):
        self.value: Any = value
        """A MarkedDict if ``is_map``, else a MarkedList (Any: the loops branch on ``is_map``)."""
        self.is_map = is_map
        self.size = 1
        self.anchor = anchor
        self.key: Any = None
        self.key_mark: tuple[str, int, int] = ("", 0, 0)
        """Where the key waiting for its value is written (meaningful while ``has_key``)."""
        self.has_key = False


_SKIP = object()
"""The key of a mapping entry that is dropped (its key was refused or repeated)."""


class _Builder:
    """Turns libyaml's events for one document into Marked values; collects the problems.

    ``errors`` holds every problem; ``fatal`` is set if one of them makes the value unusable
    (anything but a duplicate key, after which the first value is kept)."""

    def __init__(self, file: str):
        self.file = file
        self.errors: list[Diagnostic] = []
        self.fatal = False
        self.stack: list[_Frame] = []
        self.anchors: dict[str, tuple[Any, int]] = {}
        """Each anchor's value and size, once its node is complete."""
        self.open_anchors: set[str] = set()
        self.alias_values = 0
        self.root: Any = None

    def mark(self, event: Any) -> tuple[str, int, int]:
        """Where ``event`` begins, as the containers keep it: ``(file, line, column)``, 1-based."""
        m = event.start_mark
        return (self.file, m.line + 1, m.column + 1)

    def fail(self, mark: tuple[str, int, int], message: str, loc: str = "") -> None:
        self.errors.append(Diagnostic.at(_as_mark(mark), loc, message))
        self.fatal = True

    def loc(self) -> str:
        """The path of the node being built, for messages."""
        parts: list[str | int] = []
        for frame in self.stack:
            if frame.is_map:
                if frame.has_key and frame.key is not _SKIP:
                    parts.append(frame.key if isinstance(frame.key, str) else str(frame.key))
            else:
                parts.append(len(frame.value))
        return format_loc(parts)

    # -- events -----------------------------------------------------------------------------
    def scalar(self, event: Any) -> None:
        text, tag = event.value, event.tag
        mark = self.mark(event)
        if len(text) > MAX_SCALAR_CHARS:
            self.fail(mark, f"a value of {len(text):,} characters is longer than the limit of {MAX_SCALAR_CHARS:,}", self.loc())
            value: Any = None
        else:
            try:
                if tag is None:
                    value = _plain(text) if event.style == "" else text
                else:
                    value = _tagged(tag, text)
            except _ScalarError as exc:
                self.fail(mark, str(exc), self.loc())
                value = text
            if type(value) is str and event.style in ('"', "'", "|", ">") and (control := _CONTROL.search(value)):
                bad = control.group()
                self.fail(mark, f"control character U+{ord(bad):04X} in a string: not allowed", self.loc())
        if event.anchor is not None:
            self.anchors[event.anchor] = (value, 1)
        self.add(value, mark, 1, is_key_candidate=True, style=event.style)

    def alias(self, event: Any) -> None:
        mark = self.mark(event)
        name = event.anchor
        if name in self.open_anchors:
            self.fail(mark, f"recursive alias '*{name}': it is inside the collection its anchor names", self.loc())
            raise _Stop
        if name not in self.anchors:
            self.fail(mark, f"unknown alias '*{name}': no anchor '&{name}' before it", self.loc())
            self.add(None, mark, 1)
            return
        value, size = self.anchors[name]
        self.alias_values += size
        if self.alias_values > MAX_ALIAS_VALUES:
            self.fail(
                mark,
                f"aliases expand to more than {MAX_ALIAS_VALUES:,} values: write the values out, or share them with 'use:'",
                self.loc(),
            )
            raise _Stop
        self.add(copy.deepcopy(value) if isinstance(value, (MarkedDict, MarkedList)) else value, mark, size, is_key_candidate=True)

    def start(self, event: Any, is_map: bool) -> None:
        mark = self.mark(event)
        if len(self.stack) >= MAX_DEPTH:
            self.fail(mark, f"collections nested deeper than {MAX_DEPTH} levels")
            raise _Stop
        tag = event.tag
        if tag is not None and tag != "!" and tag != (_MAP if is_map else _SEQ):
            self.fail(mark, f"unsupported tag '{shown_tag(tag)}' on a {'mapping' if is_map else 'list'}: a workflow holds plain values, lists and mappings", self.loc())
        value = MarkedDict(mark) if is_map else MarkedList(mark=mark)
        if event.anchor is not None:
            self.open_anchors.add(event.anchor)
        self.stack.append(_Frame(value, is_map, event.anchor))

    def end(self) -> None:
        frame = self.stack.pop()
        if not frame.is_map:
            frame.value._item_marks = tuple(frame.value._item_marks)  # complete: see MarkedList
        if frame.anchor is not None:
            self.open_anchors.discard(frame.anchor)
            self.anchors[frame.anchor] = (frame.value, frame.size)
        self.add(frame.value, frame.value._mark, frame.size)

    # -- placing a value --------------------------------------------------------------------
    def add(self, value: Any, mark: tuple[str, int, int], size: int, is_key_candidate: bool = False, style: str | None = None) -> None:
        """Put ``value`` (written at ``mark``, ``size`` values) into the collection being built."""
        if not self.stack:
            self.root = value
            return
        frame = self.stack[-1]
        frame.size += size
        if not frame.is_map:
            frame.value.append(value)
            frame.value._item_marks.append(mark)
            return
        if not frame.has_key:
            frame.has_key, frame.key_mark, frame.key = True, mark, _SKIP  # the key is not in self.loc() yet
            frame.key = self.key(frame, value, mark, is_key_candidate, style)
            return
        key, frame.has_key = frame.key, False
        if key is not _SKIP:
            mapping = frame.value
            mapping[key] = value
            mapping._marks[key] = frame.key_mark + mark

    def key(self, frame: _Frame, key: Any, mark: tuple[str, int, int], is_scalar: bool, style: str | None) -> Any:
        """``key`` if it can be one of ``frame``'s keys, else :data:`_SKIP` with the problem recorded."""
        mapping = frame.value
        if not is_scalar or isinstance(key, (MarkedDict, MarkedList)):
            self.fail(mark, "a key must be a plain value", self.loc())
            return _SKIP
        if key == "<<" and style == "":
            self.fail(mark, "merge keys (<<) are not supported: write the keys out, or share them with 'use:'", self.loc())
            return _SKIP
        if key in mapping:
            first_line = mapping._marks[key][1]
            frame.key = key
            self.errors.append(Diagnostic.at(_as_mark(mark), self.loc(), f"duplicate key '{key}' (first defined at line {first_line})"))
            return _SKIP
        return key


_UNSEEN = object()


def _build(text: str, file: str) -> tuple[Any, _Builder]:
    """Read the one document of ``text``; raises :class:`yaml.YAMLError` on a syntax error.

    The events of most nodes (an untagged scalar or collection without an anchor, a key that is
    a new plain string) are placed here, inline: this loop runs for every node of the file. Any
    other goes through :class:`_Builder`'s methods, which check everything."""
    builder = _Builder(file)
    parser = CParser(text)
    get_event: Callable[[], Any] = parser.get_event  # libyaml's events (the stubs type them Event | None)
    stack = builder.stack
    plain_values: dict[str, Any] = {}
    """Each plain scalar's value, by its text, resolved once (workflows repeat most of them)."""
    ScalarEvent, AliasEvent, MappingStartEvent, SequenceStartEvent = yaml.ScalarEvent, yaml.AliasEvent, yaml.MappingStartEvent, yaml.SequenceStartEvent
    MappingEndEvent, SequenceEndEvent = yaml.MappingEndEvent, yaml.SequenceEndEvent
    try:
        get_event()  # the stream's start
        if isinstance(get_event(), yaml.StreamEndEvent):
            builder.fail((file, 1, 1), "the file is empty")
            return None, builder
        while True:
            event = get_event()
            kind = type(event)
            if kind is ScalarEvent:
                value, style = event.value, event.style
                if event.tag is not None or event.anchor is not None or len(value) > MAX_SCALAR_CHARS:
                    builder.scalar(event)
                    continue
                if style == "":
                    resolved = plain_values.get(value, _UNSEEN)
                    if resolved is _UNSEEN:
                        try:
                            resolved = plain_values[value] = _plain(value)
                        except _ScalarError:
                            builder.scalar(event)
                            continue
                    value = resolved
                elif _CONTROL.search(value) is not None:
                    builder.scalar(event)
                    continue
                m = event.start_mark
                mark = (file, m.line + 1, m.column + 1)
                frame = stack[-1] if stack else None
                if frame is None or (frame.is_map and not frame.has_key and (type(value) is not str or value == "<<" or value in frame.value)):
                    builder.add(value, mark, 1, is_key_candidate=True, style=style)  # the root, or a key to check
                    continue
                frame.size += 1
                container = frame.value
                if not frame.is_map:
                    container.append(value)
                    container._item_marks.append(mark)
                elif not frame.has_key:  # a new plain string key
                    frame.has_key, frame.key, frame.key_mark = True, value, mark
                else:
                    frame.has_key = False
                    key = frame.key
                    if key is not _SKIP:
                        container[key] = value
                        container._marks[key] = frame.key_mark + mark
            elif kind is MappingEndEvent or kind is SequenceEndEvent:
                builder.end()
            elif kind is MappingStartEvent or kind is SequenceStartEvent:
                is_map = kind is MappingStartEvent
                if event.tag is not None or event.anchor is not None or len(stack) >= MAX_DEPTH:
                    builder.start(event, is_map)
                    continue
                m = event.start_mark
                mark = (file, m.line + 1, m.column + 1)
                stack.append(_Frame(MarkedDict(mark) if is_map else MarkedList(mark=mark), is_map, None))
            elif kind is AliasEvent:
                builder.alias(event)
            else:  # the document's end
                break
        after = get_event()
        if isinstance(after, yaml.DocumentStartEvent):
            builder.fail(builder.mark(after), "a second YAML document: a workflow file holds one")
    except _Stop:
        pass
    finally:
        parser.dispose()
    return builder.root, builder


# ------------------------------------------------------------------------------ errors
def _line_column(text: str, index: int) -> tuple[int, int]:
    """The 1-based line and column of character ``index`` of ``text`` (lines end as libyaml ends them)."""
    before = text[:index].splitlines(keepends=True)
    if not before:
        return 1, 1
    last = before[-1]
    if last.endswith(("\n", "\r", "\x85", "\u2028", "\u2029")):
        return len(before) + 1, 1
    return len(before), len(last) + 1


def _clamped(text: str, file: str, line0: int, column0: int) -> Mark:
    """libyaml's 0-based mark as a :class:`Mark` on a real line: libyaml puts the end of the
    stream on a line past the last, which is placed at the end of the last line instead."""
    lines = text.splitlines()
    if lines and line0 >= len(lines):
        return Mark(file, len(lines), len(lines[-1]) + 1)
    return Mark(file, line0 + 1, column0 + 1)


def _where(text: str, file: str, mark: Any) -> Mark:
    return _clamped(text, file, mark.line, mark.column)


_CONTEXT = re.compile(r"while (?:parsing|scanning) (.+)")


def _syntax_message(text: str, file: str, exc: yaml.MarkedYAMLError) -> str:
    """libyaml's problem, and where the construct it was in began (``exc.context_mark``)."""
    problem = exc.problem or "invalid YAML"
    context = _CONTEXT.fullmatch(exc.context or "")
    if context is None or exc.context_mark is None:
        return f"YAML syntax error: {problem}"
    thing = context.group(1)
    began = _where(text, file, exc.context_mark)
    where = f"line {began.line}, column {began.column}"
    thing = thing[2:] if thing.startswith("a ") else thing[3:] if thing.startswith("an ") else thing
    if problem.startswith("did not find expected ',' or") or problem == "found unexpected end of stream":
        expected = problem[len("did not find ") :] if problem.startswith("did not find") else "the file ends first"
        return f"YAML syntax error: the {thing} that began at {where} is never closed ({expected})"
    return f"YAML syntax error: {problem} (in the {thing} that began at {where})"


def _control_character(text: str, file: str) -> Diagnostic | None:
    """The first character libyaml refuses in ``text``, at its line and column."""
    found = _CONTROL.search(text)
    if found is None:
        return None
    line, column = _line_column(text, found.start())
    code = ord(found.group())
    what = "a surrogate" if 0xD800 <= code <= 0xDFFF else "a non-character" if code in (0xFFFE, 0xFFFF) else "a control character"
    return Diagnostic.at(Mark(file, line, column), "", f"{what} (U+{code:04X}) is not allowed in YAML")


def parse_yaml(text: str, file: str) -> tuple[Any, list[Diagnostic]]:
    """Parse one YAML document. Returns ``(value, diagnostics)``; value is None if the document
    cannot be used (a syntax error, a refused value, a bound exceeded, an empty file)."""
    bad = _control_character(text, file)
    if bad is not None:
        return None, [bad]
    try:
        value, builder = _build(text, file)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = _where(text, file, mark) if mark is not None else Mark(file, 1, 1)
        return None, [Diagnostic.at(where, "", _syntax_message(text, file, exc))]
    except yaml.YAMLError as exc:  # a reader error: the characters are checked above, so rare
        position = getattr(exc, "position", None)
        where = Mark(file, *_line_column(text, len(text.encode("utf-8")[:position].decode("utf-8", "replace")))) if isinstance(position, int) else Mark(file, 1, 1)
        return None, [Diagnostic.at(where, "", f"YAML error: {getattr(exc, 'reason', None) or exc}")]
    if builder.fatal:
        return None, builder.errors
    return value, builder.errors


def read_yaml_file(path: Path, display: str | None = None) -> tuple[Any, list[Diagnostic]]:
    """Read and parse ``path``; ``display`` is the file name used in diagnostics."""
    name = display or str(path)
    try:
        with path.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        return None, [Diagnostic.at(Mark(name, 0, 0), "", "no such file")]
    except IsADirectoryError:
        return None, [Diagnostic.at(Mark(name, 0, 0), "", "is a directory, not a YAML file")]
    except (OSError, ValueError) as exc:
        return None, [Diagnostic.at(Mark(name, 0, 0), "", f"cannot read: {getattr(exc, 'strerror', None) or exc}")]
    if len(data) > MAX_FILE_BYTES:
        return None, [Diagnostic.at(Mark(name, 0, 0), "", f"larger than {MAX_FILE_BYTES >> 20} MiB: not a workflow")]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        start = data[: exc.start].decode("utf-8")
        line, column = _line_column(start, len(start))
        return None, [Diagnostic.at(Mark(name, line, column), "", f"not UTF-8 text (byte 0x{data[exc.start]:02x}): save the file as UTF-8")]
    return parse_yaml(text, name)
