"""Hostile YAML (issue 15): every case is exit 2 (bad input), never 3 (internal error), with one
message that names the problem, at a real line and column of the file; nothing of a file that is
not a workflow library reaches the terminal; control characters never reach it raw.

Each case runs the real ``spm validate`` in a subprocess on a real file."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import pytest
from conftest import SETUP, marked_line, run_spm, workflow

LOCATED = re.compile(r"^(?P<file>.+?):(?P<line>\d+):(?P<column>\d+): error: (?P<rest>.*)$")


def located(err: str) -> list[tuple[str, int, int, str]]:
    """``(file, line, column, rest)`` of each error line ``spm validate`` printed."""
    out = []
    for text in err.splitlines():
        m = LOCATED.match(text)
        if m:
            out.append((m["file"], int(m["line"]), int(m["column"]), m["rest"]))
    return out


def on_a_real_line(path: Path, line: int, column: int) -> bool:
    """Whether ``line:column`` (1-based) exists in the file at ``path`` (a column just past the
    end of a line included: where a line's end is the problem)."""
    lines = path.read_bytes().decode("utf-8", "replace").splitlines()
    return 1 <= line <= len(lines) and 1 <= column <= len(lines[line - 1]) + 1


def validate_bad(path: Path, words: str, line: int | None = None, file: Path | None = None, timeout: float = 60) -> tuple[int, int]:
    """Run ``spm validate path``: assert exit 2, no traceback, an error naming ``words`` at a real
    line of ``file`` (default: ``path``), at ``line`` if given. Returns the error's line and column."""
    res = run_spm("validate", path, timeout=timeout)
    assert res.code == 2, f"exit {res.code}:\n{res.err}"
    assert "Traceback" not in res.err and "internal error" not in res.err, res.err
    hits = [hit for hit in located(res.err) if words in hit[3]]
    assert hits, f"expected {words!r} in:\n{res.err}"
    where = file or path
    shown, at_line, at_column, _ = hits[0]
    assert shown == str(where), res.err
    assert on_a_real_line(where, at_line, at_column), res.err
    if line is not None:
        assert at_line == line, res.err
    return at_line, at_column


def _bomb(levels: int) -> str:
    lines = ["  a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels)]
    return "unknown_key:\n" + "\n".join(lines) + "\n"


SURGEON_ONLY = "id: proc\nphases:\n  - id: p\n    subtasks: [{id: a, performed_by: surgeon}]\n"


# ------------------------------------------------------------------------------ the cost of a document
@pytest.mark.parametrize("levels", [8, 7])
def test_an_alias_bomb_is_refused_at_once(write, levels):
    """9^8 leaves under an unknown key hung past 20 s at 2.3 GB; 9^7 took 3 s and 326 MB."""
    path = write(workflow(SURGEON_ONLY).replace("spm: 1\n", "spm: 1\n" + _bomb(levels)))
    started = time.monotonic()
    validate_bad(path, "aliases expand to more than 100,000 values", timeout=30)
    assert time.monotonic() - started < 20


def test_a_recursive_alias(write):
    path = write("spm: 1\nprocedure: &a [*a]  #!\n" + SETUP)
    line, column = validate_bad(path, "recursive alias '*a'", marked_line(path.read_text()))
    assert column == 16


def test_400_nested_flow_lists(write):
    path = write("spm: 1\nprocedure: " + "[" * 400 + "]" * 400 + "  #!\n" + SETUP)
    validate_bad(path, "collections nested deeper than 100 levels", 2)


def test_a_4301_digit_integer(write):
    path = write(workflow(SURGEON_ONLY) + "extra: " + "7" * 4301 + "  #!\n")
    validate_bad(path, "an integer of 4301 digits is too long", marked_line(path.read_text()))


@pytest.mark.parametrize(
    "value, words",
    [("!!int forty", "'forty' is not an integer (tag !!int)"), ("!!float abc", "'abc' is not a number (tag !!float)"), ("!!bool maybe", "'maybe' is not a boolean")],
)
def test_a_tagged_value_that_is_not_what_its_tag_says(write, value, words):
    """``!!bool maybe`` used to become false."""
    path = write(workflow(SURGEON_ONLY).replace("id: proc", f"id: proc\n  name: {value}  #!"))
    validate_bad(path, words, marked_line(path.read_text()))


@pytest.mark.parametrize("value", ["0x_", "._"])
def test_plain_scalars_that_look_like_numbers(write, value):
    """They are strings (they used to raise ValueError while read as numbers): a number field says so."""
    text = workflow(
        f"""
        id: proc
        phases:
          - id: p
            subtasks:
              - id: a
                type: sequence
                arm: psm1
                primitives:
                  - move_to: {{position_mm: [0, 0, -100], speed_mm_s: {value}}}  #!
        """
    )
    path = write(text)
    validate_bad(path, f"got '{value}'", marked_line(text))


@pytest.mark.parametrize("tagged", ["!!set {a: 1}", "!!omap [a: 1]", "!mine [1, 2]", "!!python/object:os.system {}"])
def test_tags_on_collections_are_not_ignored(write, tagged):
    path = write(workflow(SURGEON_ONLY) + f"extra: {tagged}  #!\n")
    validate_bad(path, "unsupported tag", marked_line(path.read_text()))


# ------------------------------------------------------------------------------ where errors are
def test_a_control_character_on_line_59_is_reported_there(write):
    """It was reported at 1:1 with a byte offset."""
    body = "id: proc\nphases:\n  - id: p\n    subtasks:\n" + "".join(f"      - {{id: s{i}, performed_by: surgeon}}\n" for i in range(60))
    lines = workflow(body).splitlines()
    assert lines[58].endswith("performed_by: surgeon}")
    lines[58] = lines[58].replace("surgeon", "surg\x01eon")
    path = write("\n".join(lines) + "\n")
    assert validate_bad(path, "a control character (U+0001) is not allowed", 59) == (59, lines[58].index("\x01") + 1)


def test_invalid_utf8_is_placed_at_its_byte(write, tmp_path):
    """It was reported at 0:0."""
    text = workflow(SURGEON_ONLY).replace("id: proc", "id: proc\n  name: Chol\u00e9cystectomie BAD")
    path = tmp_path / "latin.yaml"
    path.write_bytes(text.encode("utf-8").replace(b"BAD", b"\xe9t\xe9"))
    line = text.splitlines().index("  name: Chol\u00e9cystectomie BAD") + 1
    assert validate_bad(path, "not UTF-8 text (byte 0xe9)", line) == (line, len("  name: Chol\u00e9cystectomie ") + 1)


def test_a_syntax_error_at_the_end_of_a_file_without_a_final_newline(write):
    """It pointed one line past the end; the message also says where the list began."""
    text = workflow(SURGEON_ONLY) + "extra: [1, 2"
    path = write(text)
    lines = text.splitlines()
    assert not text.endswith("\n")
    at = validate_bad(path, f"the flow sequence that began at line {len(lines)}, column 8 is never closed", len(lines))
    assert at == (len(lines), len(lines[-1]) + 1)


def test_a_document_that_is_only_null(write):
    """It gave exit 2 with '0 errors'."""
    path = write("~\n")
    validate_bad(path, "the top level must be a mapping", 1)
    assert "0 errors" not in run_spm("validate", path).err


@pytest.mark.parametrize("char", ["\x1b", "\x07", "\x00"])
def test_esc_bel_and_nul_are_refused_and_never_printed_raw(write, char):
    text = workflow(SURGEON_ONLY).replace("id: proc", f"id: proc\n  name: red{char}[31m text  #!")
    assert text.isascii()
    path = write(text)
    validate_bad(path, f"a control character (U+{ord(char):04X}) is not allowed", marked_line(text))
    res = run_spm("validate", path)
    assert char not in res.out + res.err


def test_an_escaped_control_character_is_refused_too(write):
    text = workflow(SURGEON_ONLY).replace("id: proc", 'id: proc\n  name: "red\\e[31m"  #!')
    path = write(text)
    validate_bad(path, "control character U+001B in a string", marked_line(text))
    assert "\x1b" not in run_spm("validate", path).err


@pytest.mark.parametrize("version", ["true", "1.0"])
def test_the_schema_version_is_the_integer_1(write, version):
    """``spm: true`` and ``spm: 1.0`` were accepted as version 1 (they compare equal to it)."""
    path = write(workflow(SURGEON_ONLY).replace("spm: 1\n", f"spm: {version}  #!\n"))
    validate_bad(path, "unsupported schema version", 1)


def test_subtasks_that_are_not_a_list(write):
    """``subtasks: true`` raised TypeError."""
    text = workflow("id: proc\nphases:\n  - id: p\n    subtasks: true  #!\n")
    validate_bad(write(text), "subtasks", marked_line(text))


def test_a_grasp_point_at_minus_1e308_mm(write):
    """It raised ZeroDivisionError while the approach was planned."""
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - id: retract
                type: retraction
                arm: psm2
                params:
                  grasp_point_mm: [45, -15, -1e308]  #!
                  pull_mm: [0, 12, 8]
        """
    )
    validate_bad(write(text), "grasp_point_mm", marked_line(text))


# ------------------------------------------------------------------------------ use:
def _using(ref: str) -> str:
    return workflow(f"id: proc\nphases:\n  - id: p\n    subtasks:\n      - use: {ref}  #!\n")


def test_use_of_a_symlink_loop(write, tmp_path):
    """It raised RuntimeError."""
    os.symlink("loop.yaml", tmp_path / "loop.yaml")
    text = _using("loop.yaml#x")
    validate_bad(write(text), "cannot read loop.yaml: a loop of symbolic links", marked_line(text))


def test_use_of_a_name_too_long(write):
    """A 300-character name raised OSError."""
    text = _using("a" * 300 + ".yaml#x")
    validate_bad(write(text), "File name too long", marked_line(text))


def test_use_of_a_path_with_a_nul(write):
    """It raised ValueError; the NUL, written as an escape, is refused where it is written."""
    text = _using('"lib\\0x.yaml#x"')
    validate_bad(write(text), "control character U+0000 in a string", marked_line(text))


def test_use_of_etc_passwd_echoes_nothing_of_it(write):
    """It gave '<unknown>:0:0: error: a library file must be a mapping' (and a YAML file that is
    no library could leak its ids through 'known: ...')."""
    text = _using("/etc/passwd#root")
    path = write(text)
    validate_bad(path, "/etc/passwd is not a workflow library (a YAML mapping with 'spm: 1')", marked_line(text))
    err = run_spm("validate", path).err
    assert "<unknown>" not in err and "/bin/" not in err and "nologin" not in err
    assert len(err.splitlines()) == 2  # the error and the count


@pytest.mark.parametrize(
    "content",
    [
        "subtasks:\n  - id: secret_subtask_id\n    performed_by: surgeon\n",  # a mapping without spm: 1
        "spm: 2\nsubtasks:\n  - id: secret_subtask_id\n",
        "spm: true\nsubtasks:\n  - id: secret_subtask_id\n",
        "- secret_subtask_id\n- secret_subtask_id: [1,\n",  # not even YAML
        "secret_subtask_id: 1\nsecret_subtask_id: 2\n",  # a duplicate key would name it
        "password: !!binary c2VjcmV0X3N1YnRhc2tfaWQ=\n",
    ],
)
def test_nothing_of_a_file_that_is_not_a_library_reaches_a_message(write, content):
    write(content, "other/data.yaml")
    text = _using("other/data.yaml#secret_subtask_i")
    path = write(text)
    validate_bad(path, "other/data.yaml is not a workflow library", marked_line(text))
    res = run_spm("validate", path)
    assert "secret_subtask_id" not in res.err and "c2VjcmV0" not in res.err  # the file's, not the ref's prefix


def test_a_library_with_an_error_still_shows_its_own_errors(write):
    """A file that says ``spm: 1`` is a library: its author sees its errors, at its lines."""
    lib = write("spm: 1\nsubtasks:\n  - id: x\n    performed_by: surgeon\n  - [1,\n", "lib/broken.yaml")
    validate_bad(write(_using("lib/broken.yaml#x")), "YAML syntax error", file=lib)


def test_relative_paths_to_sibling_folders_keep_working(write, tmp_path):
    write("spm: 1\nsubtasks:\n  - id: shared\n    name: from the sibling folder\n    performed_by: surgeon\n", "lib/common.yaml")
    path = write(_using("../lib/common.yaml#shared").replace("  #!", ""), "procedures/workflow.yaml")
    res = run_spm("validate", path)
    assert res.code == 0, res.err
    assert "shared" in res.out


@pytest.mark.parametrize("value", ["0x_", ".inf", "no", "[1, 2]"])
def test_a_scalar_where_a_primitives_params_belong_is_placed_at_it(write, value):
    """Found by ``make fuzz``: ``- open_jaw: 0x_`` was reported at ``<unknown>:0:0``."""
    text = workflow(f"""
id: p
phases:
  - id: ph
    subtasks:
      - id: probe
        type: sequence
        arm: psm1
        primitives:
          - move_to: {{position_mm: [10, -5, -110], speed_mm_s: 20}}
          - open_jaw: {value}  #!
          - close_jaw: {{}}
""")
    line, column = validate_bad(write(text), "open_jaw: Input should be a valid dictionary", marked_line(text))
    assert column == text.splitlines()[line - 1].index(value) + 1
