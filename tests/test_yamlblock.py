"""The fast block-YAML reader gives libyaml's values and marks exactly, or declines.

Every case is read both ways: by :func:`spm.yamlblock.parse_block` and by libyaml's path in
:mod:`spm.yamlio`. Where the fast reader accepts a text, libyaml must accept it too and give the
same values, the same types and the same line and column for every key, value and item.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from spm.yamlblock import parse_block
from spm.yamlio import MarkedDict, MarkedList, _parse_with_libyaml, parse_yaml

ROOT = Path(__file__).resolve().parents[1]


def canonical(value):
    """``value`` with its type, and every mark, as nested tuples that compare exactly."""
    if isinstance(value, MarkedDict):
        return (
            "map",
            tuple(value.mark),
            tuple(
                ((type(k).__name__, k), tuple(value.key_mark_of(k)), tuple(value.mark_of(k)), canonical(v))
                for k, v in value.items()
            ),
        )
    if isinstance(value, MarkedList):
        return ("seq", tuple(value.mark), tuple((tuple(value.mark_of(i)), canonical(v)) for i, v in enumerate(value)))
    if isinstance(value, float) and math.isnan(value):
        return ("nan",)
    return (type(value).__name__, value)


def same_as_libyaml(text: str) -> bool:
    """True if the fast reader accepts ``text`` (and then agrees with libyaml); False if it declines."""
    fast = parse_block(text, "f.yaml")
    if fast is None:
        return False
    slow, errors = _parse_with_libyaml(text, "f.yaml")
    assert not errors and slow is not None, f"accepted what libyaml rejects: {text!r}: {errors}"
    assert canonical(fast) == canonical(slow), f"differs from libyaml: {text!r}"
    return True


ACCEPTED = [
    "a: 1\nb: [1, 2.5, -3]\nc: {d: x, e: [1, 2]}\n",
    "a:\n  b: 1\n  c:\n  d:\n\ne:\n- x\n-\n- y\nf: {}\ng: []\n",
    "h:\n   - - 1\n     - 2\n   -   k: v\n       m: n\n",
    "- id: a\n  name: x y  # comment\n- id: b\n  after: [a]\n",
    "a: on\nb: yes\nc: off\nd: no\ne: true\nf: false\ng: y\nh: True\n",
    "a: 3\nb: -2.5\nc: 1e3\nd: ~\ne: null\nf: 1:20\ng: .5\nh: 007\ni: 0x1F\nj: 1_000\nk: .inf\nl: -.inf\n",
    "'q': 'it''s'\n\"d\": \"a # b\"\nk: 'a: b'\nx: \"\"\n",
    "- [a, [b, c], {d: e}]\n- {a: 1, b: 'c', c: [], d: {}}\n- [a,]\n- {a: 1,}\n- [ a , b ]\n",
    "  indented: root\n  other: 2\n",
    "a:\n- 1\n- 2\nb: 3\n",
    "- a:\n  - x\n",
    "naïve: é\nkey: ü # c\n",
    "# only a header\n\na: 1   \n\n# trailing\n",
    "x: a#b\ny: http://host/path\nz: -x\nw: a, b [c]\n",
]

DECLINED = [
    "base: &b {x: 1}\nother: *b\n",  # anchors and aliases
    "a: !tag x\n",
    "a: |\n  text\n",
    "a: >\n  text\n",
    "a: b\n  continued\n",  # a plain scalar over two lines
    "a: 'open\n  close'\n",
    "a: [1,\n  2]\n",
    'a: "esc\\n"\n',
    "a:\tb\n",
    "a: b\r\n",
    "---\na: 1\n",
    "%YAML 1.1\n---\na: 1\n",
    "? complex\n: key\n",
    "a: 1\na: 2\n",  # a duplicate key: libyaml's path reports it
    "a: [1, {b: 1, b: 2}]\n",
    "",
    "# nothing\n",
    "just a scalar\n",
    "[1, 2]\n",
    "a: b: c\n",
    "a: [1,\n",
    "- a\nb: 1\n",
    "a: 1\n- b\n",
    "a:\n  b: 1\n c: 2\n",
    "a: [?x]\n",
    "a: {b:1}\n",
    "a: @x\n",
    "\ufeffa: 1\n",
]


@pytest.mark.parametrize("text", ACCEPTED)
def test_accepted_texts_read_as_libyaml_reads_them(text):
    assert same_as_libyaml(text)


@pytest.mark.parametrize("text", DECLINED)
def test_other_yaml_is_left_to_libyaml(text):
    assert parse_block(text, "f.yaml") is None


def test_the_workflows_take_the_fast_path():
    for path in [ROOT / "workflows" / "cholecystectomy.yaml", *sorted((ROOT / "workflows" / "lib").glob("*.yaml"))]:
        assert same_as_libyaml(path.read_text(encoding="utf-8")), path


def test_a_generated_benchmark_workflow_takes_the_fast_path():
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_validate", ROOT / "bench" / "validate.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert same_as_libyaml(bench.generate(50))


def test_errors_still_come_from_libyaml():
    value, errors = parse_yaml("a: 1\nb: 2\na: 3\n", "f.yaml")
    assert value == {"a": 1, "b": 2} and [(e.line, e.column, e.loc) for e in errors] == [(3, 1, "a")]


# ---------------------------------------------------------------------- random texts
SCALARS = [
    "a", "b c", "1", "-2", "3.5", "1e3", ".5", "007", "0x1F", "1_000", "+1", "~", "null", "NULL", "true", "True", "yes",
    "on", ".inf", ".nan", "1:20", "a:b", "a#b", "'q'", "'it''s'", '"dq"', "''", "-x", "?x", ":x", "-", "a ]", "a,b",
    "[a]", "{a: 1}", "[]", "{}", "&a x", "*a", "!t x", "|", "%x", "@x", "a: b", "a :b", "é", "x'y", "1.", "0", "-0",
    "<<", "a  b", "[1, 2]", "[ ]", "[a,]", "[,]", "[a,,b]", "{a: 1,}", "{a}", "{a: }", "[a: 1]", "{a: [1, {b: c}]}",
    "['x', \"y\"]", "{'k': v}", "[a b, c]", "{a:1}", "[-1, -2.5]", "[- a]", "[?x]", "[a #c]", "[a] #c", "[a]#c",
    "'a' #c", "x #c", '"a\\nb"', "'multi", "[open", "a:", "{k: [1, 2, 3], s: 12}", "{ a : 1 }",
]
KEYS = ["a", "b", "id", "x y", "1", "2.5", "true", "on", "'q'", '"dq"', "-k", "a:b", "a#b", "?k", "~", "é", "[k]", "k "]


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
            r, gap = rng.random(), rng.choice([" ", " ", "   "])
            if depth < 3 and r < 0.25:
                lines.append(" " * indent + "-" + gap + rng.choice(KEYS) + ": " + rng.choice(SCALARS))
                for _ in range(rng.randint(0, 2)):
                    col = indent + 1 + len(gap) + rng.choice([0, 0, 0, 1, -1])
                    lines.append(" " * col + rng.choice(KEYS) + ": " + rng.choice(SCALARS))
            elif depth < 3 and r < 0.35:
                lines.append(" " * indent + "-" + rng.choice(["", " # c"]))
                _block(rng, depth + 1, indent + rng.choice([0, 1, 2, 2]), lines)
            elif depth < 3 and r < 0.42:
                lines.append(" " * indent + "-" + gap + "- " + rng.choice(SCALARS))
            else:
                lines.append(" " * indent + "-" + gap + rng.choice(SCALARS))


def _mutated(rng: random.Random, text: str) -> str:
    chars = list(text)
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(len(chars) + 1)
        if rng.random() < 0.4 and chars:
            del chars[min(i, len(chars) - 1)]
        else:
            chars.insert(i, rng.choice(" -:#,[]{}'\"\na1"))
    return "".join(chars)


def test_random_texts_read_as_libyaml_reads_them_or_are_declined():
    rng = random.Random(20240611)
    workflow = (ROOT / "workflows" / "cholecystectomy.yaml").read_text(encoding="utf-8")
    accepted = 0
    for _ in range(3000):
        if rng.random() < 0.2:
            text = _mutated(rng, workflow)
        else:
            lines: list[str] = []
            _block(rng, 0, rng.choice([0, 0, 1, 2]), lines)
            text = "\n".join(lines) + "\n"
            if rng.random() < 0.3:
                text = _mutated(rng, text)
        accepted += same_as_libyaml(text)
    assert accepted > 300  # the comparison above really ran on many texts


def test_marks_past_the_packed_column_range_stay_exact():
    """A line too long for packed marks (columns from 2**20 - 1 on) is left to libyaml, whose
    marks are kept as they are, the containers' own included."""
    near = 2**20 - 1
    for text in ("k:\n" + " " * (near - 2) + "a:\n", "k:\n" + " " * (near - 1) + "-\n"):  # a null's mark at column 2**20
        assert parse_block(text, "f.yaml") is None
    value, errors = parse_yaml("a: [" + "1, " * 400000 + "[2]]\n", "f.yaml")
    assert not errors
    assert tuple(value["a"].mark_of(400000)) == ("f.yaml", 1, 1200005) == tuple(value["a"][400000].mark)
