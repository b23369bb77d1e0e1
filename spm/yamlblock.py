"""A fast reader for block-style YAML, the way workflows are written, with exact marks.

Workflows use a small part of YAML: block mappings and sequences, flow collections on one line
(``[0, 0, -110]``, ``{angle_deg: 40}``), plain and one-line quoted scalars, and comments. This
module reads exactly that, a line at a time, into the same :class:`~spm.yamlio.MarkedDict` and
:class:`~spm.yamlio.MarkedList` values, with the same line and column for every key, value and
item, as libyaml's path in :mod:`spm.yamlio`. It is several times faster, because it builds the
result directly instead of a node tree of Python objects first, and keeps marks as packed ints
(see :func:`spm.yamlio.pack_mark`).

Anything else makes it *decline* (:func:`parse_block` returns None) and the caller parses the
text with libyaml, which also reports every error: anchors, aliases and tags; block scalars
(``|``, ``>``) and scalars or flow collections over several lines; escapes in double quotes;
tabs, carriage returns and unusual characters; document markers and directives; complex keys;
duplicate keys; and any line it cannot read, which includes every syntax error. It never guesses:
what it does not fully read, it declines. ``tests/test_yamlblock.py`` checks it against libyaml.

Inside the reader a line is known by ``base``, its packed mark at column 0: the packed mark of
0-based column ``c`` is ``base | (c + 1)``. Inside a flow collection, which is all on one line,
marks are the column ``c + 1`` alone, on the collection's own line (see :func:`spm.yamlio._as_mark`).
"""

from __future__ import annotations

import re
from typing import Any

from spm.yamlio import COLUMN_BITS, COLUMN_MASK, RESOLVED_FIRST, MarkedDict, MarkedList, resolve_plain

_MAX_KEY = 1024
"""libyaml's limit on the length of an implicit key."""

_UNUSUAL = re.compile("[^\n\x20-\x7e\xa0-\u2027\u202a-\ud7ff\ue000-\ufefe\uff00-\ufffd\U00010000-\U0010ffff]")
"""Characters left to libyaml: controls, tabs, CR, NEL, the line and paragraph separators, BOM."""

_NOT_PLAIN_START = frozenset("[]{},#&*!|>'\"%@`")
"""Characters that cannot start a plain scalar (``[``, ``{`` and quotes start other nodes)."""

_PLAIN = r"(?:[^\s,\[\]{}:#'\"&*!|>%@`?-]|-(?=[^\s,\[\]{}:#]))[^,\[\]{}:#]*"
"""A plain scalar inside a flow collection, trailing spaces included. A ``:`` or ``#`` in it, which
YAML allows in some places, is not matched: what follows then reads as nothing, and declines. So is
a leading ``?``, which libyaml reads there as a complex key even before a non-space."""

_FLOW_TOKEN = re.compile(
    r" *(?:([\[\]{},])"  # 1: an indicator
    r"|(: )"  # 2: a key's colon
    r"|'((?:[^']|'')*)'"  # 3: a single-quoted scalar
    r'|"([^"\\]*)"'  # 4: a double-quoted scalar without escapes
    r"|(" + _PLAIN + r"))"  # 5: a plain scalar
)
"""One token inside a flow collection, after optional spaces (the general flow reader)."""

_FLAT_SEQ = re.compile(r"\[([^\[\]{}'\"#:]*)\]")
"""A flow sequence of plain scalars only, e.g. ``[0, 0, -110]`` (the fast case)."""

_FLAT_ENTRY = re.compile(r" *(" + _PLAIN + r"): +(?:(\[[^\[\]{}'\"#:]*\])|(" + _PLAIN + r"))([,}])")
"""One ``key: value`` of a flow mapping whose value is plain or a flat sequence, and the ``,`` or
``}`` after it (the fast case; the key and a plain value keep their trailing spaces)."""

_SINGLE_QUOTED = re.compile(r"'((?:[^']|'')*)'")
_DOUBLE_QUOTED = re.compile(r'"([^"\\]*)"')



_PENDING = object()
"""The value of a key with nothing after it on its line (yet)."""

_SKIP, _ENTRY, _ITEM_ENTRY, _ITEM_VALUE, _ITEM_PENDING, _SCALAR, _OTHER = (object() for _ in range(7))
"""The kinds of line :meth:`_BlockReader._classify` tells apart."""


class _Decline(Exception):
    """The text uses YAML that this reader leaves to libyaml."""


class _Frame:
    """A block mapping or sequence still open, at column ``indent`` (0-based)."""

    __slots__ = ("indent", "node", "is_map", "indentless", "pending", "pending_key", "pending_key_mark", "pending_mark")

    def __init__(self, indent: int, node: MarkedDict | MarkedList, is_map: bool, indentless: bool = False):
        self.indent = indent
        self.node = node
        self.is_map = is_map
        self.indentless = indentless
        """A sequence at its parent key's own indentation (``key:`` then ``- item`` below it)."""
        self.pending = False
        """The last key (or ``-``) had nothing after it on its line: its value may follow below.
        Then ``pending_key`` (in a mapping), ``pending_key_mark`` and ``pending_mark`` are set, the
        last being where libyaml puts the null the value is if nothing follows: after the indicator."""


def _plain_may_start(text: str) -> bool:
    """Whether ``text`` (not empty) can be a plain scalar as far as its first characters go."""
    first = text[0]
    if first in _NOT_PLAIN_START:
        return False
    if first in "-?:":
        return len(text) > 1 and text[1] not in " :#,[]{}"
    return True


def _flow_plain_may_start(text: str) -> bool:
    """:func:`_plain_may_start` inside a flow collection, where ``?`` always starts a complex key."""
    first = text[0]
    if first in _NOT_PLAIN_START or first == "?" or first == ":":
        return False
    return first != "-" or (len(text) > 1 and text[1] not in " :#,[]{}")


class _Resolved(dict):
    """The plain scalars of one text, resolved once each (workflows repeat many): ``resolved[text]``."""

    def __missing__(self, text: str) -> Any:
        value = self[text] = resolve_plain(text)
        return value


def parse_block(text: str, file: str) -> Any | None:
    """The value of ``text`` with marks in ``file``, or None where libyaml must read it."""
    if "\t" in text or "\r" in text or (not text.isascii() and _UNUSUAL.search(text)):
        return None
    try:
        return _BlockReader(file).read(text)
    except _Decline:
        return None


def _new_list(file: str, base: int, col: int) -> MarkedList:
    """An empty :class:`MarkedList` marked at column ``col`` of the line ``base``."""
    seq = MarkedList.__new__(MarkedList)
    seq._file = file
    seq._at = base | (col + 1)
    seq.item_marks = []
    return seq


def _new_dict(file: str, base: int, col: int) -> MarkedDict:
    """An empty :class:`MarkedDict` marked at column ``col`` of the line ``base``."""
    mapping = MarkedDict.__new__(MarkedDict)
    mapping._file = file
    mapping._at = base | (col + 1)
    mapping.key_marks = {}
    mapping.value_marks = {}
    return mapping


class _BlockReader:
    """One parse: a stack of open block collections, fed one line at a time."""

    def __init__(self, file: str):
        self.file = file
        self.stack: list[_Frame] = []
        self.root: Any = None
        self.resolved = _Resolved()
        self.shapes: dict[str, tuple] = {}
        """Key lines already read, by their text (see :meth:`_entry_shape`)."""

    # ------------------------------------------------------------------ lines
    def read(self, text: str) -> Any:
        """The value of ``text``. Each distinct line text is classified once (:meth:`_classify`);
        the usual lines (a ``key: ...`` entry, a ``- ...`` item) are then placed right here, and
        the rest through :meth:`_line`, on the same stack."""
        lines = text.split("\n")
        if len(text) + 2 > COLUMN_MASK and max(map(len, lines)) + 2 > COLUMN_MASK:
            raise _Decline  # a column (up to a line's length + 2, after a last '-') would not fit in a packed mark
        step = 1 << COLUMN_BITS
        stack = self.stack
        kinds: dict[str, tuple] = {}
        classify = self._classify
        placed = self._placed
        entry = self._entry
        file = self.file
        for base, line in zip(range(step, (len(lines) + 1) * step, step), lines):
            kind = kinds.get(line)
            if kind is None:
                kind = kinds[line] = classify(line, base)
            what = kind[0]
            if what is _SKIP:
                continue
            col = kind[1]
            if what is _OTHER or not stack:
                self._line(line, base, col, kind[2])
                continue
            top = stack[-1]
            if top.pending:
                dash = kind[2]
                if col > top.indent or (col == top.indent and dash and top.is_map):
                    # the value of the pending key or '-' starts on this line
                    top.pending = False
                    if what is _SCALAR:
                        value = placed(kind[3], kind[4], base)
                    else:
                        value = _new_list(file, base, col) if dash else _new_dict(file, base, col)
                    parent = top.node
                    if top.is_map:
                        key = top.pending_key
                        parent[key] = value
                        parent.key_marks[key] = top.pending_key_mark
                        parent.value_marks[key] = base | (col + 1)
                    else:
                        parent.append(value)
                        parent.item_marks.append(base | (col + 1))
                    if what is _SCALAR:
                        continue
                    top = _Frame(col, value, not dash, dash and top.is_map and col == top.indent)
                    stack.append(top)
                else:
                    self._fill_null(top)
            while col < top.indent:
                stack.pop()
                if not stack:
                    raise _Decline  # less indented than the top-level collection
                top = stack[-1]
            if col > top.indent:
                raise _Decline  # a scalar continued on this line, or bad indentation
            if what is _ENTRY:
                if not top.is_map:
                    self._line(line, base, col, False)  # ends an indentless sequence, or declines
                    continue
            elif what is _SCALAR or top.is_map:
                raise _Decline  # a scalar where a key or item belongs, or '- ' where a key belongs
            elif what is _ITEM_ENTRY:  # '- key: ...': a mapping starts at column p as the item
                p = kind[4]
                node = _new_dict(file, base, p)
                seq = top.node
                seq.append(node)
                seq.item_marks.append(base | (p + 1))
                top = _Frame(p, node, True)
                stack.append(top)
                col = p
            elif what is _ITEM_VALUE:
                seq = top.node
                seq.append(placed(kind[3], kind[4], base))
                seq.item_marks.append(base | (kind[5] + 1))
                continue
            else:  # _ITEM_PENDING: '-' alone, its value below (or null)
                top.pending = True
                top.pending_mark = base | (col + 2)
                continue
            entry(top, line, base, col, kind[3])  # a 'key: ...' entry of the mapping ``top`` at ``col``
        if not stack:
            raise _Decline  # nothing but comments: libyaml's path reports the empty file
        top = stack[-1]
        if top.pending:
            self._fill_null(top)
        return self.root

    def _classify(self, line: str, base: int) -> tuple:
        """What the line ``line`` (first read on the line ``base``) is, whatever its place: a
        tuple ``(kind, col, dash, ...)``, ``col`` where its content starts and ``dash`` whether
        that is ``- ``. ``(_SKIP,)`` for a blank or comment line; ``(_ENTRY, col, False, shape)``
        for ``key: ...`` (``shape`` as :meth:`_entry_shape` gives it); ``(_ITEM_ENTRY, col, True,
        shape, p)`` for ``- key: ...`` with the key at ``p``; ``(_ITEM_VALUE, col, True, value,
        base, p)`` for ``- value`` with the value at ``p``; ``(_ITEM_PENDING, col, True)`` for
        ``-`` alone; ``(_SCALAR, col, False, value, base)`` for a value alone; ``(_OTHER, col,
        dash)`` for the rest (``- - x``), placed by :meth:`_line`. Raises :class:`_Decline` for what
        this reader never reads, wherever it stands."""
        content = line.lstrip(" ")
        if not content or content[0] == "#":
            return (_SKIP,)
        col = len(line) - len(content)
        if col == 0 and (content[0] == "%" or content.startswith("---") or content.startswith("...")):
            raise _Decline  # directives and document markers
        n = len(line)
        if not (content[0] == "-" and (len(content) == 1 or content[1] == " ")):
            shape = self._read_entry(line, base, col)
            if shape is None:
                return (_SCALAR, col, False, self._inline(line, base, col), base)
            return (_ENTRY, col, False, shape)
        p = col + 1
        while p < n and line[p] == " ":
            p += 1
        if p == n or line[p] == "#":
            return (_ITEM_PENDING, col, True)
        if line[p] == "-" and (p + 1 == n or line[p + 1] == " "):
            return (_OTHER, col, True)
        shape = self._read_entry(line, base, p)
        if shape is None:
            return (_ITEM_VALUE, col, True, self._inline(line, base, p), base, p)
        return (_ITEM_ENTRY, col, True, shape, p)

    def _line(self, s: str, base: int, col: int, dash: bool) -> None:
        """Place the line ``s`` (content from column ``col``; ``dash``: it starts with ``- ``)."""
        stack = self.stack
        if not stack:
            self._start(s, base, col, dash, None)
            return
        while True:
            top = stack[-1]
            if top.pending:
                if col > top.indent or (col == top.indent and dash and top.is_map):
                    top.pending = False
                    self._start(s, base, col, dash, top)
                    return
                self._fill_null(top)
            if col < top.indent:
                stack.pop()
                if not stack:
                    raise _Decline  # less indented than the top-level collection
                continue
            if col > top.indent:
                raise _Decline  # a scalar continued on this line, or bad indentation
            if top.is_map:
                if dash:
                    raise _Decline  # '- ' where a key belongs
                self._entry(top, s, base, col, None)
            elif dash:
                self._item(top, s, base, col)
            elif top.indentless:
                stack.pop()  # the sequence under a key ends; the key's mapping goes on
                continue
            else:
                raise _Decline  # a key where '- ' belongs
            return

    # ------------------------------------------------------------------ block nodes
    def _start(self, s: str, base: int, col: int, dash: bool, parent: _Frame | None) -> None:
        """A node begins at ``col`` on this line: the value of ``parent``'s pending key or item."""
        if dash:
            seq = _new_list(self.file, base, col)
            self._attach(parent, seq, base | (col + 1))
            frame = _Frame(col, seq, False, parent is not None and parent.is_map and col == parent.indent)
            self.stack.append(frame)
            self._item(frame, s, base, col)
            return
        shape = self._entry_shape(s, base, col)
        if shape is not None:
            mapping = _new_dict(self.file, base, col)
            self._attach(parent, mapping, base | (col + 1))
            frame = _Frame(col, mapping, True)
            self.stack.append(frame)
            self._entry(frame, s, base, col, shape)
            return
        if parent is None:
            raise _Decline  # a scalar or flow collection at the top: left to libyaml
        self._attach(parent, self._inline(s, base, col), base | (col + 1))

    def _attach(self, parent: _Frame | None, value: Any, mark: int) -> None:
        """``value`` becomes the top-level node, or the value of ``parent``'s pending key or item."""
        if parent is None:
            self.root = value
        elif parent.is_map:
            key = parent.pending_key
            node = parent.node
            node[key] = value
            node.key_marks[key] = parent.pending_key_mark
            node.value_marks[key] = mark
        else:
            parent.node.append(value)
            parent.node.item_marks.append(mark)

    def _fill_null(self, frame: _Frame) -> None:
        """Nothing followed a pending key or ``-``: its value is null."""
        frame.pending = False
        self._attach(frame, None, frame.pending_mark)

    def _item(self, frame: _Frame, s: str, base: int, col: int) -> None:
        """``- ...`` at ``col`` in the sequence of ``frame``."""
        n = len(s)
        p = col + 1
        while p < n and s[p] == " ":
            p += 1
        if p == n or s[p] == "#":
            frame.pending = True
            frame.pending_mark = base | (col + 2)
            return
        self._start(s, base, p, s[p] == "-" and (p + 1 == n or s[p + 1] == " "), frame)

    def _entry(self, frame: _Frame, s: str, base: int, col: int, shape: tuple | None) -> None:
        """``key: ...`` at ``col`` in the mapping of ``frame`` (``shape``: the line's, if already read)."""
        if shape is None:
            shape = self._entry_shape(s, base, col)
            if shape is None:
                raise _Decline  # a scalar where a key belongs
        _col, key, value_col, value, read_at = shape
        node = frame.node
        if key in node:
            raise _Decline  # a duplicate key: libyaml's path reports it
        if value is _PENDING:
            frame.pending = True
            frame.pending_key = key
            frame.pending_key_mark = base | (col + 1)
            frame.pending_mark = base | value_col
            return
        value = self._placed(value, read_at, base)
        node[key] = value
        node.key_marks[key] = base | (col + 1)
        node.value_marks[key] = base | value_col

    def _entry_shape(self, s: str, base: int, col: int) -> tuple | None:
        """What a ``key: ...`` line at ``col`` holds, or None if it holds no key: ``(col, key,
        value column (1-based; for a pending key, where its null would be), value or _PENDING,
        base of the line it was read on)``. Read once per distinct line text: workflows repeat
        many lines word for word, whose values are then shared (scalars) or copied (collections)."""
        shape = self.shapes.get(s)
        if shape is not None and shape[0] == col:
            return shape
        shape = self._read_entry(s, base, col)
        if shape is not None:
            self.shapes[s] = shape
        return shape

    def _read_entry(self, s: str, base: int, col: int) -> tuple | None:
        """:meth:`_entry_shape` of the line ``s``, read now."""
        found = self._key(s, col)
        if found is None:
            return None
        key, colon = found
        n = len(s)
        p = colon + 1
        while p < n and s[p] == " ":
            p += 1
        if p == n or s[p] == "#":
            return (col, key, colon + 2, _PENDING, base)
        return (col, key, p + 1, self._inline(s, base, p), base)

    def _placed(self, value: Any, read_at: int, base: int) -> Any:
        """``value``, read on the line ``read_at``, as the value on the line ``base``: itself if
        that is the same line or it is a scalar (shared), else a copy (:meth:`_relocated`)."""
        if read_at != base and (type(value) is MarkedDict or type(value) is MarkedList):
            return self._relocated(value, base)
        return value

    def _relocated(self, value: MarkedDict | MarkedList, base: int) -> MarkedDict | MarkedList:
        """A copy of the flow collection ``value``, read on another line of the same text, for the
        line ``base``. The marks inside a flow collection are columns on its own line, so the copy
        shares them; only the collections nested in it are copied in turn."""
        if type(value) is MarkedList:
            copied = MarkedList.__new__(MarkedList)
            copied.extend(value)
            copied.item_marks = value.item_marks
            for i, item in enumerate(value):
                if type(item) is MarkedDict or type(item) is MarkedList:
                    copied[i] = self._relocated(item, base)
        else:
            copied = MarkedDict.__new__(MarkedDict)
            copied.update(value)
            copied.key_marks = value.key_marks
            copied.value_marks = value.value_marks
            for key, item in value.items():
                if type(item) is MarkedDict or type(item) is MarkedList:
                    copied[key] = self._relocated(item, base)
        copied._file = self.file
        copied._at = base | (value._at & COLUMN_MASK)
        return copied

    def _key(self, s: str, col: int) -> tuple[Any, int] | None:
        """If the line holds ``key:`` at ``col``, the key and the index of its colon; else None."""
        first = s[col]
        n = len(s)
        if first == "'" or first == '"':
            key, end = self._quoted(s, col)
            while end < n and s[end] == " ":
                end += 1
            if end < n and s[end] == ":" and (end + 1 == n or s[end + 1] == " "):
                return key, end
            return None
        if first == "[" or first == "{":
            return None
        colon = s.find(":", col)
        while colon != -1 and colon + 1 < n and s[colon + 1] != " ":
            colon = s.find(":", colon + 1)
        if colon == -1:
            return None
        text = s[col:colon].rstrip(" ")
        if not text or " #" in text or len(text) > _MAX_KEY or not _plain_may_start(text):
            raise _Decline
        return self.resolved[text], colon

    # ------------------------------------------------------------------ scalars and flow
    def _quoted(self, s: str, p: int) -> tuple[str, int]:
        """The one-line quoted scalar at ``s[p]`` and the index after its closing quote."""
        if s[p] == "'":
            m = _SINGLE_QUOTED.match(s, p)
            if m is None:
                raise _Decline  # continues on the next line
            return m.group(1).replace("''", "'"), m.end()
        m = _DOUBLE_QUOTED.match(s, p)
        if m is None:
            raise _Decline  # escapes, or continues on the next line
        return m.group(1), m.end()

    def _inline(self, s: str, base: int, p: int) -> Any:
        """The scalar or flow collection at ``s[p]`` that ends the line (a comment may follow)."""
        first = s[p]
        if first == "[" or first == "{":
            value, end = self._flow(s, base, p)
        elif first == "'" or first == '"':
            value, end = self._quoted(s, p)
        else:
            comment = s.find(" #", p)
            text = (s[p:] if comment == -1 else s[p:comment]).rstrip(" ")
            if ": " in text or text[-1] == ":" or not _plain_may_start(text):
                raise _Decline
            return self.resolved[text] if text[0] in RESOLVED_FIRST else text
        if end < len(s):
            rest = s[end:].lstrip(" ")
            if rest and (rest[0] != "#" or s[end] != " "):
                raise _Decline  # more after a quoted scalar or flow collection than a comment
        return value

    def _flow(self, s: str, base: int, p: int) -> tuple[MarkedDict | MarkedList, int]:
        """The flow collection opening at ``s[p]``, closed on this line; and the index after it."""
        if s[p] == "[":
            m = _FLAT_SEQ.match(s, p)
            if m is not None:
                return self._flat_seq(m.group(1), base, p), m.end()
            return self._flow_seq(s, base, p)
        found = self._flat_map(s, base, p)
        return found if found is not None else self._flow_map(s, base, p)

    def _flat_seq(self, inner: str, base: int, p: int) -> MarkedList:
        """The flow sequence ``[inner]`` opening at ``s[p]``, ``inner`` holding plain scalars only."""
        seq = _new_list(self.file, base, p)
        marks = seq.item_marks
        resolved = self.resolved
        at = p + 2  # the mark (a column: on the sequence's line) of the current item's first character
        parts = inner.split(",")
        last = len(parts) - 1
        for i, part in enumerate(parts):
            text = part.strip(" ")
            if text:
                if not _flow_plain_may_start(text):
                    raise _Decline
                seq.append(resolved[text])
                marks.append(at + part.find(text[0]))  # after the leading spaces
            elif i != last or (i and not parts[i - 1].strip(" ")) or (last and i == 0):
                raise _Decline  # an empty entry: '[a,,b]', '[,]'; only '[]' or 'a,]' may end empty
            at += len(part) + 1
        return seq

    def _flat_map(self, s: str, base: int, p: int) -> tuple[MarkedDict, int] | None:
        """The flow mapping opening at ``s[p]`` if all its values are plain or flat sequences."""
        mapping = _new_dict(self.file, base, p)
        key_marks, value_marks = mapping.key_marks, mapping.value_marks
        match = _FLAT_ENTRY.match
        pos = p + 1
        while True:
            m = match(s, pos)
            if m is None:
                return None  # '{}', a trailing comma, quotes, nesting...: the general case
            key = self.resolved[m.group(1).rstrip(" ")]  # the pattern only matches a valid plain key
            if key in mapping:
                raise _Decline  # a duplicate key
            key_marks[key] = m.start(1) + 1
            seq = m.group(2)
            if seq is not None:
                start = m.start(2)
                mapping[key] = self._flat_seq(seq[1:-1], base, start)
            else:
                start = m.start(3)
                mapping[key] = self.resolved[m.group(3).rstrip(" ")]
            value_marks[key] = start + 1
            if m.group(4) == "}":
                return mapping, m.end()
            pos = m.end()

    def _flow_seq(self, s: str, base: int, p: int) -> tuple[MarkedList, int]:
        """Any flow sequence opening at ``s[p]`` and closed on this line (the general case)."""
        match = _FLOW_TOKEN.match
        seq = _new_list(self.file, base, p)
        marks = seq.item_marks
        m = match(s, p + 1)
        if m is not None and m.group(1) == "]":
            return seq, m.end()
        pos = p + 1
        while True:
            value, mark, pos = self._flow_node(s, base, pos)
            seq.append(value)
            marks.append(mark)
            m = match(s, pos)
            if m is None:
                raise _Decline
            token = m.group(1)
            if token == "]":
                return seq, m.end()
            if token != ",":
                raise _Decline
            pos = m.end()
            m = match(s, pos)
            if m is not None and m.group(1) == "]":  # a trailing comma
                return seq, m.end()

    def _flow_map(self, s: str, base: int, p: int) -> tuple[MarkedDict, int]:
        """Any flow mapping opening at ``s[p]`` and closed on this line (the general case)."""
        match = _FLOW_TOKEN.match
        mapping = _new_dict(self.file, base, p)
        key_marks, value_marks = mapping.key_marks, mapping.value_marks
        m = match(s, p + 1)
        if m is not None and m.group(1) == "}":
            return mapping, m.end()
        pos = p + 1
        while True:
            key, key_mark, pos = self._flow_node(s, base, pos)
            if isinstance(key, (MarkedDict, MarkedList)) or key in mapping:
                raise _Decline  # a collection as a key, or a duplicate key
            m = match(s, pos)
            if m is None or m.group(2) is None:
                raise _Decline  # a key without ': value'
            value, mark, pos = self._flow_node(s, base, m.end())
            mapping[key] = value
            key_marks[key] = key_mark
            value_marks[key] = mark
            m = match(s, pos)
            if m is None:
                raise _Decline
            token = m.group(1)
            if token == "}":
                return mapping, m.end()
            if token != ",":
                raise _Decline
            pos = m.end()
            m = match(s, pos)
            if m is not None and m.group(1) == "}":  # a trailing comma
                return mapping, m.end()

    def _flow_node(self, s: str, base: int, pos: int) -> tuple[Any, int, int]:
        """The scalar or collection after optional spaces at ``pos``: value, packed mark, end."""
        m = _FLOW_TOKEN.match(s, pos)
        if m is None:
            raise _Decline
        kind = m.lastindex
        start = m.start(kind)
        if kind == 5:
            return self.resolved[m.group(5).rstrip(" ")], start + 1, m.end()
        if kind == 3:  # the mark is the opening quote's
            return m.group(3).replace("''", "'"), start, m.end()
        if kind == 4:
            return m.group(4), start, m.end()
        if kind == 1 and m.group(1) in "[{":
            value, end = self._flow(s, base, start)
            return value, start + 1, end
        raise _Decline  # ',', a closing bracket or ': ' where a value belongs
