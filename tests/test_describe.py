"""``spm describe``: docstrings dedented, each param's constraints, and a Mermaid diagram of states
and transitions only."""

from __future__ import annotations

import re
from typing import Annotated, Literal

from annotated_types import Len
from conftest import run_spm
from pydantic import BaseModel, Field

from spm.cli.describe_cmd import _fields, type_text


def _section(text: str, start: str, end: str) -> list[str]:
    return text.split(start, 1)[1].split(end, 1)[0].splitlines()


def test_a_subtask_docstring_is_dedented():
    res = run_spm("describe", "retraction")
    assert res.code == 0, res.err
    lines = res.out.splitlines()
    assert "Grasp tissue at a point, pull it by a displacement and hold it." in lines
    assert any(line.startswith("The arm keeps holding after the subtask succeeds") for line in lines), res.out
    assert not any(line.startswith("    The arm keeps holding") for line in lines)


def test_params_show_their_constraints():
    out = run_spm("describe", "retraction").out
    params = _section(out, "params:\n", "\n\n")
    assert '  grasp_point_mm: [number, number, number] | "operator" (required)' in params
    assert "  speed_mm_s: number > 0 (default 10.0)" in params
    assert "  release_at: phase_end | never (default \"phase_end\")" in params
    out = run_spm("describe", "blunt_dissection").out
    params = _section(out, "params:\n", "\n\n")
    assert "  exposed_fraction: number > 0, <= 1 (default 0.9)" in params
    assert "  max_iterations: integer >= 1 (default 60)" in params
    assert "  depth_range_mm: [number, number] (default [250.0, 500.0])" in params
    at = params.index('  line: DissectionLine | "operator" (required)')
    assert params[at + 3 : at + 5] == ["    start_px: [number, number] (required)", "    end_px: [number, number] (required)"]  # a nested model's fields under it


def test_a_multi_line_param_description_stays_indented():
    out = run_spm("describe", "move_to").out
    params = _section(out, "params:\n", "\n\n")
    at = params.index("  jaw_direction: [number, number, number] | null (default null)")
    assert params[at + 1].startswith("      Direction the jaws open along")
    assert params[at + 2].startswith("      axis); default: as close to the base x axis")


def test_every_constraint_kind_is_shown():
    class Inner(BaseModel):
        """An inner model."""

        k: int = 1

    class Params(BaseModel):
        gain: float = Field(1.0, gt=0, lt=5)
        count: int = Field(3, ge=1, le=9)
        ratio: float | None = Field(None, ge=0)
        name: str = Field("a", min_length=1, max_length=8)
        many: Annotated[list[float], Len(2, 6)] = [0.0, 1.0]
        some: Annotated[list[int], Len(1)] = [1]
        mode: Literal["a", "b"] = "a"
        inner: Inner = Inner()
        inners: list[Inner] = []

    lines = _fields(Params.model_json_schema())
    assert lines[:7] == [
        "  gain: number > 0, < 5 (default 1.0)",
        "  count: integer >= 1, <= 9 (default 3)",
        "  ratio: number >= 0 | null (default null)",
        '  name: string length 1-8 (default "a")',
        "  many: list of number (2-6 items) (default [0.0, 1.0])",
        "  some: list of integer (at least 1 item) (default [1])",
        '  mode: a | b (default "a")',
    ]
    assert lines[7:] == [
        '  inner: Inner (default {"k": 1})',
        "      An inner model.",
        "    k: integer (default 1)",
        "  inners: list of Inner (default [])",
        "      An inner model.",
        "    k: integer (default 1)",
    ]
    assert type_text({"type": "array", "items": {"type": "number", "exclusiveMinimum": 0}, "minItems": 3, "maxItems": 3}) == "[number > 0, number > 0, number > 0]"


def test_the_state_machine_has_states_and_transitions_without_styling():
    for args in (("describe", "retraction"), ("describe", "blunt_dissection")):
        out = run_spm(*args).out
        diagram = out.split("```mermaid\n", 1)[1].split("```", 1)[0]
        assert "stateDiagram-v2" in diagram
        assert not re.search(r"classDef|^\s*[cC]lass\s|s_default|s_active", diagram, re.M), diagram
        assert "\n\n\n" not in diagram
    retraction = run_spm("describe", "retraction", "--json").json()
    machine = retraction["state_machine"]
    assert "classDef" not in machine and "s_default" not in machine
    for line in ("  state \"approach\" as approach", "  approach --> grasp: at_tissue", "  approach --> safe_stop: fail | abort | refuse", "  [*] --> approach"):
        assert line in machine.splitlines()
    assert not retraction["doc"].splitlines()[2].startswith(" ")  # dedented in --json too
