"""The YAML reader: marks, duplicate keys, YAML 1.1 booleans, tags, bounds, syntax errors.

Marks are checked against libyaml's own node tree (PyYAML's C composer), an independent reader of
the same events: every key, value and item must carry the line and column of its node there.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest
import yaml

from spm.load import yamlio
from spm.load.yamlio import MAX_ALIAS_VALUES, MAX_DEPTH, MAX_SCALAR_CHARS, MarkedDict, MarkedList, locate, parse_yaml, read_yaml_file

ROOT = Path(__file__).resolve().parents[1]


def test_marks_are_one_based_lines_and_columns():
    value, errors = parse_yaml("a:\n  b: [1, 2]\n  c: {d: x}\n", "f.yaml")
    assert not errors
    assert value.mark_of("a").line == 2
    b = value["a"]
    assert b.mark_of("b").line == 2 and b.mark_of("b").column == 6
    assert b["b"].mark_of(1).column == 10
    assert locate(value, ("a", "c", "d")).line == 3
    assert locate(value, ("a", "zz", 3)).line == 2  # deepest existing node: the mapping at a


def test_only_true_and_false_are_booleans():
    value, _ = parse_yaml("a: on\nb: yes\nc: off\nd: no\ne: true\nf: false\ng: y\nh: True\n", "f.yaml")
    assert value == {"a": "on", "b": "yes", "c": "off", "d": "no", "e": True, "f": False, "g": "y", "h": "True"}


def test_numbers_and_nulls():
    value, _ = parse_yaml("a: 3\nb: -2.5\nc: 1e3\nd: ~\ne: null\nf: 1:20\ng: .5\nh: 007\ni: 0x1F\nj: 1_000\nk: -.inf\n", "f.yaml")
    assert value == {"a": 3, "b": -2.5, "c": 1000.0, "d": None, "e": None, "f": "1:20", "g": 0.5, "h": "007", "i": 31, "j": 1000, "k": -math.inf}
    assert all(type(value[k]) is t for k, t in (("a", int), ("c", float), ("i", int), ("f", str)))


def test_plain_scalars_that_only_look_like_numbers_are_strings():
    value, errors = parse_yaml("a: 0x_\nb: ._\nc: 0x\nd: 1.2.3\ne: +\nf: '1'\n", "f.yaml")
    assert not errors
    assert value == {"a": "0x_", "b": "._", "c": "0x", "d": "1.2.3", "e": "+", "f": "1"}


def test_every_duplicate_key_is_reported_and_the_first_kept():
    value, errors = parse_yaml("a: 1\nb: 2\na: 3\nb: 4\n", "f.yaml")
    assert value == {"a": 1, "b": 2}
    assert [(e.line, e.column, e.loc) for e in errors] == [(3, 1, "a"), (4, 1, "b")]
    assert "first defined at line 1" in errors[0].message


def test_anchors_and_aliases_resolve_as_copies():
    value, errors = parse_yaml("base: &b {x: 1}\nother: *b\n", "f.yaml")
    assert not errors and value["other"] == {"x": 1} and isinstance(value["other"], MarkedDict)
    assert value["other"] is not value["base"]
    assert tuple(value.mark_of("other")) == ("f.yaml", 2, 8)  # where the alias is used


# ------------------------------------------------------------------------------ errors
def test_syntax_error_names_where_the_construct_began():
    value, errors = parse_yaml("a: 1\nb: [1,\nc: 2\n", "f.yaml")
    assert value is None and len(errors) == 1
    assert (errors[0].line, errors[0].column) == (3, 5)  # where libyaml gives up: the end of the file
    assert errors[0].message == "YAML syntax error: the flow sequence that began at line 2, column 4 is never closed (expected ',' or ']')"


def test_a_syntax_error_at_the_end_of_a_file_is_on_its_last_line():
    for text in ("spm: 1\nprocedure: [1, 2", "spm: 1\nprocedure: [1, 2\n", "a: 'open"):
        _, (error,) = parse_yaml(text, "f.yaml")
        lines = text.splitlines()
        assert (error.line, error.column) == (len(lines), len(lines[-1]) + 1), (text, error)
        assert "never closed" in error.message


@pytest.mark.parametrize(
    "text, where, words",
    [
        ("a: 1\n" * 58 + "b: x\x01y\n", (59, 5), "control character (U+0001)"),
        ("a: é\nb: \x1b[31m\n", (2, 4), "U+001B"),
        ("a: \x07\n", (1, 4), "U+0007"),
        ("a: x\x00\n", (1, 5), "U+0000"),
        ("a: x\r\nb: y\x7f\n", (2, 5), "U+007F"),
        ('a: "x\\e[31m"\n', (1, 4), "control character U+001B in a string"),
        ("a: 'x'\nb: \"\\0\"\n", (2, 4), "control character U+0000 in a string"),
    ],
)
def test_control_characters_are_refused_at_their_line_and_column(text, where, words):
    value, (error,) = parse_yaml(text, "f.yaml")
    assert value is None
    assert (error.line, error.column) == where and words in error.message, error


def test_tabs_and_line_breaks_in_strings_are_kept():
    value, errors = parse_yaml('a: "x\\ty\\nz"\nb: |\n  one\n  two\n', "f.yaml")
    assert not errors and value == {"a": "x\ty\nz", "b": "one\ntwo\n"}


@pytest.mark.parametrize(
    "text, words",
    [
        ("a: !!int forty\n", "'forty' is not an integer (tag !!int)"),
        ("a: !!float abc\n", "'abc' is not a number (tag !!float)"),
        ("a: !!bool maybe\n", "'maybe' is not a boolean (tag !!bool)"),
        ("a: !!null x\n", "'x' is not null"),
        ("a: !!binary aGVsbG8=\n", "unsupported tag '!!binary'"),
        ("a: !!timestamp 2001-12-14\n", "unsupported tag '!!timestamp'"),
        ("a: !!python/object:os.system x\n", "unsupported tag '!!python/object:os.system'"),
        ("a: !local x\n", "unsupported tag '!local'"),
        ("a: !!set {x: 1}\n", "unsupported tag '!!set' on a mapping"),
        ("a: !!omap [x: 1]\n", "unsupported tag '!!omap' on a list"),
        ("a: !thing [1]\n", "unsupported tag '!thing' on a list"),
        ("a: " + "1" * 4301 + "\n", "an integer of 4301 digits is too long"),
    ],
)
def test_a_tagged_value_must_be_what_its_tag_says(text, words):
    value, (error,) = parse_yaml(text, "f.yaml")
    assert value is None and (error.line, error.column) == (1, 4) and words in error.message, error


def test_the_core_tags_are_read():
    value, errors = parse_yaml("a: !!int '3'\nb: !!float 2\nc: !!str 1\nd: !!bool true\ne: !!null ~\nf: !!map {x: 1}\ng: !!seq [1]\nh: ! 7\n", "f.yaml")
    assert not errors
    assert value == {"a": 3, "b": 2.0, "c": "1", "d": True, "e": None, "f": {"x": 1}, "g": [1], "h": "7"}
    assert type(value["b"]) is float


def test_aliases_are_bounded():
    levels = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 8):
        levels.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    value, (error,) = parse_yaml("\n".join(levels) + "\n", "f.yaml")
    assert value is None and f"aliases expand to more than {MAX_ALIAS_VALUES:,} values" in error.message
    assert error.line in range(2, 9) and error.column > 1
    value, errors = parse_yaml("\n".join(levels[:4]) + "\n", "f.yaml")  # 9^4 leaves are fine
    assert not errors and len(value["a3"][8][8][8]) == 9


def test_a_recursive_alias_is_refused():
    value, (error,) = parse_yaml("procedure: &a [*a]\n", "f.yaml")
    assert value is None and (error.line, error.column) == (1, 16) and "recursive alias '*a'" in error.message
    value, (error,) = parse_yaml("a: &m {b: [1, {c: *m}]}\n", "f.yaml")
    assert value is None and "recursive alias '*m'" in error.message
    value, (error,) = parse_yaml("a: *nowhere\n", "f.yaml")
    assert value is None and "unknown alias '*nowhere'" in error.message


def test_nesting_is_bounded():
    value, (error,) = parse_yaml("procedure: " + "[" * 400 + "]" * 400 + "\n", "f.yaml")
    assert value is None and (error.line, error.column) == (1, 12 + MAX_DEPTH - 1)  # the root mapping is the first level
    assert f"nested deeper than {MAX_DEPTH} levels" in error.message
    block = "".join("  " * i + f"k{i}:\n" for i in range(MAX_DEPTH + 5))
    value, (error,) = parse_yaml(block, "f.yaml")
    assert value is None and error.line == MAX_DEPTH + 1 and f"nested deeper than {MAX_DEPTH} levels" in error.message
    value, errors = parse_yaml("a: " + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1) + "\n", "f.yaml")
    assert not errors


def test_scalars_are_bounded():
    value, (error,) = parse_yaml("a: 1\nb: '" + "x" * (MAX_SCALAR_CHARS + 1) + "'\n", "f.yaml")
    assert value is None and (error.line, error.column) == (2, 4) and f"longer than the limit of {MAX_SCALAR_CHARS:,}" in error.message
    value, errors = parse_yaml("a: " + "x" * MAX_SCALAR_CHARS + "\n", "f.yaml")
    assert not errors and len(value["a"]) == MAX_SCALAR_CHARS


def test_what_the_loader_refuses_in_keys():
    value, errors = parse_yaml("? [a, b]\n: 1\n<<: {x: 1}\nc: 2\n", "f.yaml")
    assert value is None
    assert [(e.line, e.column) for e in errors] == [(1, 3), (3, 1)]
    assert "a key must be a plain value" in errors[0].message and "merge keys (<<) are not supported" in errors[1].message
    value, errors = parse_yaml("'<<': 1\n", "f.yaml")  # quoted, it is a plain key
    assert not errors and value == {"<<": 1}


def test_empty_files_and_second_documents():
    for text in ("", "# nothing\n", "\n\n"):
        value, (error,) = parse_yaml(text, "f.yaml")
        assert value is None and error.message == "the file is empty" and (error.line, error.column) == (1, 1)
    value, errors = parse_yaml("~\n", "f.yaml")
    assert value is None and errors == []  # a document that is null: the caller says what it needed
    value, (error,) = parse_yaml("a: 1\n---\nb: 2\n", "f.yaml")
    assert value is None and (error.line, error.column) == (2, 1) and "second YAML document" in error.message


def test_a_file_that_is_not_utf8_is_refused_at_the_byte(tmp_path):
    path = tmp_path / "w.yaml"
    path.write_bytes(b"spm: 1\nname: caf\xc3\xa9 \xff\xfe\n")
    value, (error,) = read_yaml_file(path)
    assert value is None and (error.line, error.column) == (2, 12) and "not UTF-8 text (byte 0xff)" in error.message


def test_files_too_large_and_paths_that_cannot_be_read(tmp_path, monkeypatch):
    big = tmp_path / "big.yaml"
    big.write_text("a: 1\n" * 100)
    monkeypatch.setattr(yamlio, "MAX_FILE_BYTES", 100)
    value, (error,) = read_yaml_file(big)
    assert value is None and "larger than" in error.message
    monkeypatch.undo()
    for path, words in ((tmp_path / ("x" * 300 + ".yaml"), "File name too long"), (tmp_path, "is a directory"), (tmp_path / "none.yaml", "no such file")):
        value, (error,) = read_yaml_file(path)
        assert value is None and words in error.message, error


# ------------------------------------------------------------------------------ marks against libyaml's nodes
def from_nodes(node: yaml.Node, file: str = "f.yaml"):
    """The containers and marks libyaml's own composer gives, as nested tuples."""

    def mark(n):
        return (file, n.start_mark.line + 1, n.start_mark.column + 1)

    if isinstance(node, yaml.MappingNode):
        return ("map", mark(node), tuple((k.value, mark(k), mark(v), from_nodes(v, file)) for k, v in node.value))
    if isinstance(node, yaml.SequenceNode):
        return ("seq", mark(node), tuple((mark(v), from_nodes(v, file)) for v in node.value))
    return ("scalar",)


def from_reader(value):
    """The same shape of what :func:`parse_yaml` gives (keys written back as text)."""
    if isinstance(value, MarkedDict):
        keys = []
        for k, v in value.items():
            keys.append((k, tuple(value.key_mark_of(k)), tuple(value.mark_of(k)), from_reader(v)))
        return ("map", tuple(value.mark), tuple(keys))
    if isinstance(value, MarkedList):
        return ("seq", tuple(value.mark), tuple((tuple(value.mark_of(i)), from_reader(v)) for i, v in enumerate(value)))
    return ("scalar",)


def _same_keys(nodes, ours):
    """``nodes`` with each key replaced by the key :func:`parse_yaml` made of it, so that the
    two shapes compare (``1: x`` has the key 1, not '1')."""
    if nodes[0] == "map":
        return ("map", nodes[1], tuple((k2, km, vm, _same_keys(n, o)) for (k, km, vm, n), (k2, *_r, o) in zip(nodes[2], ours[2])))
    if nodes[0] == "seq":
        return ("seq", nodes[1], tuple((m, _same_keys(n, o[1])) for (m, n), o in zip(nodes[2], ours[2])))
    return nodes


def same_marks_as_libyaml(text: str) -> None:
    ours, errors = parse_yaml(text, "f.yaml")
    assert not errors, errors
    nodes = from_nodes(yaml.compose(text, Loader=yaml.CSafeLoader))
    mine = from_reader(ours)
    assert _same_keys(nodes, mine) == mine, text


MARKED = [
    "a: 1\nb: [1, 2.5, -3]\nc: {d: x, e: [1, 2]}\n",
    "a:\n  b: 1\n  c:\n  d:\n\ne:\n- x\n-\n- y\nf: {}\ng: []\n",
    "h:\n   - - 1\n     - 2\n   -   k: v\n       m: n\n",
    "- id: a\n  name: x y  # comment\n- id: b\n  after: [a]\n",
    "'q': 'it''s'\n\"d\": \"a # b\"\nk: 'a: b'\nx: \"\"\n",
    "- [a, [b, c], {d: e}]\n- {a: 1, b: 'c', c: [], d: {}}\n- [a,]\n- {a: 1,}\n- [ a , b ]\n",
    "  indented: root\n  other: 2\n",
    "a:\n- 1\n- 2\nb: 3\n",
    "naïve: é\nkey: ü # c\n",
    "a: |\n  text\n  more\nb: >\n  folded\nc: 'multi\n  line'\nd: [1,\n  2]\n",
    "---\na: 1\n...\n",
    "a:\tb\r\nc: d\r\n",
    "a: [1, " + "2, " * 2000 + "[3]]\n",
]


@pytest.mark.parametrize("text", MARKED)
def test_marks_are_libyamls(text):
    same_marks_as_libyaml(text)


def test_the_shipped_workflows_and_a_generated_one_have_libyamls_marks():
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_validate", ROOT / "bench" / "validate.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    for path in [ROOT / "workflows" / "cholecystectomy.yaml", *sorted((ROOT / "workflows" / "lib").glob("*.yaml"))]:
        same_marks_as_libyaml(path.read_text(encoding="utf-8"))
    same_marks_as_libyaml(bench.generate(50))


SCALARS = [
    "a", "b c", "1", "-2", "3.5", "1e3", ".5", "007", "0x1F", "1_000", "+1", "~", "null", "true", "yes", "on", ".inf",
    ".nan", "1:20", "a:b", "a#b", "'q'", "'it''s'", '"dq"', "''", "-x", "?x", ":x", "-", "a ]", "a,b", "[a]", "{a: 1}",
    "[]", "{}", "&a x", "*a", "!t x", "!!int x", "!!str 1", "|", "%x", "@x", "a: b", "é", "1.", "0", "-0", "<<", "[1, 2]",
    "[a,]", "[,]", "{a: 1,}", "{a}", "{a: }", "[a: 1]", "{a: [1, {b: c}]}", "['x', \"y\"]", "[a #c]", "[a] #c", '"a\\nb"',
    "'multi", "[open", "a:", "0x_", "._", '"\\e"',
]
KEYS = ["a", "b", "id", "x y", "1", "2.5", "true", "on", "'q'", '"dq"', "-k", "a:b", "?k", "~", "é", "[k]", "k ", "<<", "&k a", "*k"]


def _block(rng: random.Random, depth: int, indent: int, lines: list[str]) -> None:
    for _ in range(rng.randint(1, 4)):
        if rng.random() < 0.5:
            key = rng.choice(KEYS)
            if depth < 3 and rng.random() < 0.35:
                lines.append(" " * indent + key + ":" + rng.choice(["", "", "  # c"]))
                _block(rng, depth + 1, indent + rng.choice([0, 1, 2, 2, 4]), lines)
            else:
                lines.append(" " * indent + key + ":" + rng.choice([" ", "  "]) + rng.choice(SCALARS) + rng.choice(["", "", " # c"]))
        else:
            gap = rng.choice([" ", " ", "   "])
            if depth < 3 and rng.random() < 0.3:
                lines.append(" " * indent + "-" + rng.choice(["", " # c"]))
                _block(rng, depth + 1, indent + rng.choice([0, 1, 2, 2]), lines)
            else:
                lines.append(" " * indent + "-" + gap + rng.choice(SCALARS))


def _mutated(rng: random.Random, text: str) -> str:
    chars = list(text)
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(len(chars) + 1)
        if rng.random() < 0.4 and chars:
            del chars[min(i, len(chars) - 1)]
        else:
            chars.insert(i, rng.choice(" -:#,[]{}'\"\na1&*!\t"))
    return "".join(chars)


def _on_a_real_line(text: str, error) -> bool:
    lines = text.splitlines() or [""]
    return 1 <= error.line <= len(lines) and 1 <= error.column <= len(lines[error.line - 1]) + 1


def test_random_texts_have_libyamls_marks_or_errors_on_real_lines():
    """Whatever libyaml's composer reads without error, the reader reads with the same marks, or
    refuses with errors on real lines (a tag, a merge key, a duplicate key, a key that is a
    collection); whatever libyaml refuses, the reader refuses, on a real line."""
    rng = random.Random(20240611)
    workflow = (ROOT / "workflows" / "cholecystectomy.yaml").read_text(encoding="utf-8")
    compared = refused = 0
    for _ in range(3000):
        if rng.random() < 0.2:
            text = _mutated(rng, workflow)
        else:
            lines: list[str] = []
            _block(rng, 0, rng.choice([0, 0, 1, 2]), lines)
            text = "\n".join(lines) + rng.choice(["\n", ""])
            if rng.random() < 0.3:
                text = _mutated(rng, text)
        ours, errors = parse_yaml(text, "f.yaml")
        try:
            node = yaml.compose(text, Loader=yaml.CSafeLoader)
        except yaml.YAMLError:
            node = "refused"
        assert all(_on_a_real_line(text, e) for e in errors), (text, errors)
        if node == "refused":
            assert ours is None and errors, text
            refused += 1
        elif not errors and node is not None and not any(c in text for c in "*"):
            compared += 1
            mine = from_reader(ours)
            assert _same_keys(from_nodes(node), mine) == mine, text
    assert compared > 300 and refused > 300  # both comparisons really ran on many texts
