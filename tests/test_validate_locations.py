"""Problems of a plan point at the param that set the quantity at fault, at its own line and column,
once each; a move that ends outside the workspace is reported at that move only."""

from __future__ import annotations

import types

import pytest
from conftest import SETUP, marked_line, run_spm, workflow

from spm.diagnostics import WorkflowError
from spm.hookspecs import hookimpl
from spm.model.workflow import NonNegativeFloat, PositiveFloat, StrictModel
from spm.plan.validate import validate_file
from spm.plugins import build_registry, new_plugin_manager
from spm.subtask import SubtaskPlugin


def column_of(text: str, token: str) -> int:
    """1-based column of ``token`` on the ``#!`` line of ``text``."""
    line = text.splitlines()[marked_line(text) - 1]
    assert line.count(token) == 1, (token, line)
    return line.index(token) + 1


def errors_of(path) -> list[dict]:
    res = run_spm("validate", path, "--json")
    assert res.code == 2, res.out + res.err
    return res.json()["errors"]


def test_a_speed_over_the_limit_is_one_error_at_the_speed_param(write):
    """The retraction's speed_mm_s drives its approach and, at the phase end, its retreat (two
    moves): one error, at the value, naming both calls."""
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
                  grasp_point_mm: [10, -5, -120]
                  pull_mm: [0, 12, 8]
                  speed_mm_s: 50  #!
        """
    )
    path = write(text)
    errors = errors_of(path)
    assert errors == [
        {
            "file": str(path),
            "line": marked_line(text),
            "column": column_of(text, "50"),
            "loc": "procedure.phases[0].subtasks[0].params.speed_mm_s",
            "message": "speed 50.0 mm/s exceeds the limit 30.0 mm/s of psm2 (in approach, retreat)",
        }
    ]
    res = run_spm("validate", path)
    assert res.err.splitlines() == [f"{path}:{marked_line(text)}:{column_of(text, '50')}: error: {errors[0]['loc']}: {errors[0]['message']}", "1 error; nothing was run"]


def test_a_grasp_point_outside_the_workspace_is_one_error_at_it(write):
    """The grasp point makes the approach end outside; the moves after it start outside and are
    not reported again (nor at the next line)."""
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
                  pull_mm: [0, 12, 8]
                  grasp_point_mm: [10, -5, -300]  #!
        """
    )
    errors = errors_of(write(text))
    assert len(errors) == 1, errors
    (error,) = errors
    assert (error["line"], error["column"]) == (marked_line(text), column_of(text, "[10, -5, -300]"))
    assert error["loc"] == "procedure.phases[0].subtasks[0].params.grasp_point_mm"
    assert "outside the workspace of psm2" in error["message"] and error["message"].endswith("(in approach)")


def test_a_move_outside_the_workspace_is_reported_once_at_its_position(write):
    """In a sequence, the move that leaves the workspace is reported at its position_mm; the
    primitives after it (penetrate, pull_out, retreat from out there) are not reported."""
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - id: probe
                type: sequence
                arm: psm1
                primitives:
                  - move_to: {position_mm: [0, 0, -110], speed_mm_s: 10}
                  - move_to: {position_mm: [0, 0, -250], speed_mm_s: 10}  #!
                  - penetrate: {depth_mm: 3, speed_mm_s: 2}
                  - pull_out: {distance_mm: 6, speed_mm_s: 5}
                  - retreat: {speed_mm_s: 20}
        """
    )
    errors = errors_of(write(text))
    assert [(e["line"], e["column"], e["loc"]) for e in errors] == [
        (marked_line(text), column_of(text, "[0, 0, -250]"), "procedure.phases[0].subtasks[0].primitives[1].move_to.position_mm")
    ], errors
    assert errors[0]["message"] == "waypoint 1 (move_to): position [0.0, 0.0, -201.0] mm is outside the workspace of psm1: insertion 201.0 mm outside [25.0, 200.0] mm"


def test_a_later_problem_of_its_own_is_still_reported(write):
    """Leaving out the consequences of a bad move hides nothing else: a speed over the limit
    further on is reported at its own value."""
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - id: probe
                type: sequence
                arm: psm1
                primitives:
                  - move_to: {position_mm: [0, 0, -250], speed_mm_s: 10}
                  - penetrate: {depth_mm: 3, speed_mm_s: 80}  #!
        """
    )
    errors = errors_of(write(text))
    assert [(e["line"], e["loc"]) for e in errors] == [
        (marked_line(text) - 1, "procedure.phases[0].subtasks[0].primitives[0].move_to.position_mm"),
        (marked_line(text), "procedure.phases[0].subtasks[0].primitives[1].penetrate.speed_mm_s"),
    ], errors
    assert errors[1]["column"] == column_of(text, "80")
    assert "speed 80.0 mm/s exceeds the limit 30.0 mm/s" in errors[1]["message"]


def test_a_jaw_angle_points_at_the_angle(write):
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - id: probe
                type: sequence
                arm: psm1
                primitives:
                  - open_jaw: {speed_deg_s: 30, angle_deg: 95}  #!
        """
    )
    (error,) = errors_of(write(text))
    assert (error["line"], error["column"], error["loc"]) == (marked_line(text), column_of(text, "95"), "procedure.phases[0].subtasks[0].primitives[0].open_jaw.angle_deg")


def test_a_param_left_at_its_default_is_named_at_the_subtask(write):
    """With the arm limited to 5 mm/s, the default speed_mm_s (10) is over it: the error names
    the param and points at the subtask, where it would be written."""
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - id: retract  #!
                type: retraction
                arm: psm2
                params: {grasp_point_mm: [10, -5, -120], pull_mm: [0, 12, 8]}
        """,
        SETUP.replace(
            "speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}\n      safe_pose: {position_mm: [0, 0, -40]}\n  cameras",
            "speed_limits: {linear_mm_s: 5, jaw_deg_s: 90}\n      safe_pose: {position_mm: [0, 0, -40]}\n  cameras",
        ),
    )
    errors = errors_of(write(text))
    assert [(e["line"], e["loc"], e["message"]) for e in errors] == [
        (marked_line(text), "procedure.phases[0].subtasks[0].params.speed_mm_s", "speed 10.0 mm/s exceeds the limit 5.0 mm/s of psm2 (in approach, retreat)")
    ], errors


def test_an_override_in_with_is_pointed_at_where_it_is_written(write):
    """A param set by 'with:' on a library subtask: the error is at the 'with:' value."""
    write("spm: 1\nsubtasks:\n  - id: r\n    type: retraction\n    arm: psm2\n    params: {grasp_point_mm: [10, -5, -120], pull_mm: [0, 12, 8]}\n", "lib/r.yaml")
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - use: lib/r.yaml#r
                with: {pull_speed_mm_s: 45}  #!
        """
    )
    path = write(text)
    (error,) = errors_of(path)
    assert (error["file"], error["line"], error["column"]) == (str(path), marked_line(text), column_of(text, "45"))
    assert error["loc"] == "procedure.phases[0].subtasks[0].params.pull_speed_mm_s"
    assert error["message"] == "speed 45.0 mm/s exceeds the limit 30.0 mm/s of psm2 (in pull)"


# ---------------------------------------------------------------- a plugin's own calls


class ProbeParams(StrictModel):
    speed_mm_s: PositiveFloat = 10.0
    depth_mm: NonNegativeFloat = 2.0
    point_mm: list[float] = [0.0, 0.0, -110.0]


class Probing(SubtaskPlugin):
    """Eight moves at one speed from one param, a press to a computed depth."""

    name = "probing"
    summary = "a test subtask whose static plan is built from its params"
    Params = ProbeParams

    def static_plan(self, ctx):
        p = ctx.params
        calls = []
        for k in range(8):  # unlabelled: each call is named after its primitive, the same name eight times
            position = [p.point_mm[0] + k, p.point_mm[1], p.point_mm[2]]
            calls.append(ctx.call("move_to", position_mm=position, speed_mm_s=p.speed_mm_s, from_param={"position_mm": "point_mm"}))
        calls.append(ctx.call("penetrate", "press", depth_mm=p.depth_mm, speed_mm_s=2))
        return calls


class Misnamed(Probing):
    name = "misnamed"

    def static_plan(self, ctx):
        return [ctx.call("move_to", position_mm=[0, 0, -110], from_param={"position_mm": "piont_mm"})]


@pytest.fixture(scope="module")
def registry():
    module = types.ModuleType("probing_plugin")
    module.spm_register_subtasks = hookimpl(lambda register: (register(Probing()), register(Misnamed())))
    pm = new_plugin_manager(load_entry_points=False)
    pm.register(module, name="probing_plugin")
    return build_registry(pm)


def _diagnostics(write, registry, params: str, type_: str = "probing"):
    text = workflow(
        f"""
        id: proc
        phases:
          - id: p
            subtasks:
              - id: a
                type: {type_}
                arm: psm1
                params:
        """.rstrip(" ")
        + "".join(f"                  {line}\n" for line in params.strip().splitlines())
    )
    with pytest.raises(WorkflowError) as caught:
        validate_file(write(text), registry)
    return caught.value.diagnostics, text


def test_one_bad_speed_used_by_eight_calls_is_one_error(write, registry):
    """The same param in eight unlabelled calls: one diagnostic, at the param (not eight at the subtask)."""
    errors, text = _diagnostics(write, registry, "speed_mm_s: 45  #!")
    assert [(e.line, e.column, e.loc, e.message) for e in errors] == [
        (marked_line(text), column_of(text, "45"), "procedure.phases[0].subtasks[0].params.speed_mm_s", "speed 45.0 mm/s exceeds the limit 30.0 mm/s of psm1 (in move_to)")
    ]


def test_a_computed_position_points_at_the_param_it_is_named_after(write, registry):
    errors, text = _diagnostics(write, registry, "point_mm: [0, 0, -300]  #!")
    assert len(errors) == 1, errors  # the first move ends outside; the seven after it start there
    assert (errors[0].line, errors[0].column, errors[0].loc) == (marked_line(text), column_of(text, "[0, 0, -300]"), "procedure.phases[0].subtasks[0].params.point_mm")


def test_a_value_the_primitive_refuses_points_at_the_param_it_was_passed(write, registry):
    """depth_mm 0 is a valid param of the subtask but not of 'penetrate' (> 0): the plugin's
    PlanError points at depth_mm, matched by value."""
    errors, text = _diagnostics(write, registry, "depth_mm: 0  #!")
    assert [(e.line, e.column, e.loc) for e in errors] == [(marked_line(text), column_of(text, "0"), "procedure.phases[0].subtasks[0].params.depth_mm")]
    assert "built invalid params for primitive 'penetrate'" in errors[0].message


def test_from_param_naming_no_param_is_a_clear_error(write, registry):
    errors, _ = _diagnostics(write, registry, "speed_mm_s: 10", type_="misnamed")
    assert [e.loc for e in errors] == ["procedure.phases[0].subtasks[0]"]
    assert "from_param names 'piont_mm', which is not a param of the subtask" in errors[0].message


def test_identical_diagnostics_are_reported_once():
    from spm.diagnostics import Diagnostic, Mark

    same = Diagnostic.at(Mark("w.yaml", 3, 5), "a.b", "bad")
    error = WorkflowError([same, Diagnostic.at(Mark("w.yaml", 1, 1), "a", "other"), same])
    assert error.diagnostics == [Diagnostic.at(Mark("w.yaml", 1, 1), "a", "other"), same]
