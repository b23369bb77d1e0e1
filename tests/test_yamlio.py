"""The YAML reader: marks, duplicate keys, YAML 1.1 booleans, syntax errors."""

from spm.yamlio import MarkedDict, locate, parse_yaml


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
    value, _ = parse_yaml("a: 3\nb: -2.5\nc: 1e3\nd: ~\ne: null\nf: 1:20\ng: .5\nh: 007\n", "f.yaml")
    assert value == {"a": 3, "b": -2.5, "c": 1000.0, "d": None, "e": None, "f": "1:20", "g": 0.5, "h": "007"}


def test_every_duplicate_key_is_reported_and_the_first_kept():
    value, errors = parse_yaml("a: 1\nb: 2\na: 3\nb: 4\n", "f.yaml")
    assert value == {"a": 1, "b": 2}
    assert [(e.line, e.loc) for e in errors] == [(3, "a"), (4, "b")]
    assert "first defined at line 1" in errors[0].message


def test_syntax_error_has_a_line():
    value, errors = parse_yaml("a: [1,\nb: 2\n", "f.yaml")
    assert value is None and len(errors) == 1
    assert errors[0].line >= 2 and "YAML syntax error" in errors[0].message


def test_anchors_and_aliases_resolve():
    value, errors = parse_yaml("base: &b {x: 1}\nother: *b\n", "f.yaml")
    assert not errors and value["other"] == {"x": 1} and isinstance(value["other"], MarkedDict)
