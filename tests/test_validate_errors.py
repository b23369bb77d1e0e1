"""Every kind of bad input is reported through the real CLI with its file and line, exit 2."""

from __future__ import annotations

import pytest
from conftest import marked_line, run_spm, workflow

from spm.diagnostics import WorkflowError

GOOD_RETRACTION = """
        - id: retract
          type: retraction
          arm: psm2
          params: {grasp_point_mm: [10, -5, -120], pull_mm: [0, 12, 8]}
"""

CASES = {
    "duplicate_key": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    performed_by: surgeon
                    performed_by: robot  #!
            """
        ),
        "duplicate key 'performed_by'",
    ),
    "unknown_subtask_type": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    type: retractoin  #!
                    arm: psm2
            """
        ),
        "unknown subtask type 'retractoin' (did you mean 'retraction'?)",
    ),
    "bad_param_value": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    type: retraction
                    arm: psm2
                    params:
                      grasp_point_mm: [10, -5, -120]
                      pull_mm: [0, 12, 8]
                      speed_mm_s: fast  #!
            """
        ),
        "params.speed_mm_s: Input should be a valid number, got 'fast'",
    ),
    "yaml11_boolean_is_not_a_boolean": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    type: retraction
                    arm: psm2
                    params:
                      grasp_point_mm: [10, -5, -120]
                      pull_mm: [0, 12, 8]
                      retreat_after_release: yes  #!
            """
        ),
        "Input should be a valid boolean, got 'yes'",
    ),
    "unknown_arm": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    type: retraction
                    arm: psm3  #!
                    params: {grasp_point_mm: [10, -5, -120], pull_mm: [0, 12, 8]}
            """
        ),
        "unknown arm 'psm3'",
    ),
    "pose_outside_workspace": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    type: sequence
                    arm: psm1
                    primitives:
                      - move_to: {position_mm: [0, 0, -100]}
                      - move_to: {position_mm: [0, 0, -250], speed_mm_s: 10}  #!
            """
        ),
        "insertion 201.0 mm outside [25.0, 200.0] mm",
    ),
    "speed_over_limit": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    type: sequence
                    arm: psm1
                    primitives:
                      - move_to: {position_mm: [0, 0, -100], speed_mm_s: 80}  #!
            """
        ),
        "speed 80.0 mm/s exceeds the limit 30.0 mm/s of psm1",
    ),
    "after_names_later_subtask": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    performed_by: surgeon
                    after: [b]  #!
                  - id: b
                    performed_by: surgeon
            """
        ),
        "'b' comes later in the procedure",
    ),
    "after_names_unknown_subtask": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: first
                    performed_by: surgeon
                  - id: b
                    performed_by: surgeon
                    after: [frist]  #!
            """
        ),
        "unknown subtask 'frist' (did you mean 'first'?)",
    ),
    "duplicate_subtask_id": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    performed_by: surgeon
              - id: q
                subtasks:
                  - id: a  #!
                    performed_by: surgeon
            """
        ),
        "duplicate subtask id 'a' (first defined at line",
    ),
    "wrong_spm_version": (
        "spm: 2  #!\nprocedure: {id: p, phases: []}\nsetup: {arms: {psm1: {}}}\n",
        "unsupported schema version 2",
    ),
    "yaml_syntax_error": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks: [{id: a, performed_by: surgeon}
            """
        )
        + "bad: [\n",
        "YAML syntax error",
    ),
    "top_level_not_a_mapping": ("- spm: 1  #!\n- procedure: {}\n", "the top level must be a mapping"),
    "empty_file": ("#!\n", "the file is empty"),
    "unknown_top_level_key": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks: [{id: a, performed_by: surgeon}]
            """
        )
        + "setpu: {}  #!\n",
        "unknown field 'setpu' (did you mean 'setup'?)",
    ),
    "bad_id": (
        workflow(
            """
            id: Proc-1  #!
            phases:
              - id: p
                subtasks: [{id: a, performed_by: surgeon}]
            """
        ),
        "'Proc-1' is not a valid id",
    ),
    "number_not_finite": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    type: sequence
                    arm: psm1
                    primitives:
                      - move_to: {position_mm: [.nan, 0, -100]}  #!
            """
        ),
        "Input should be a finite number, got nan",
    ),
    "missing_retractor_jaw_primitive": (
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: a
                    type: sequence
                    arm: psm1
                    primitives:
                      - open_jaw: {angle_deg: 95}  #!
            """
        ),
        "jaw angle 95.0 deg outside [-40.0, 80.0] deg",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_reports_file_line_and_exits_2(case, write):
    text, message = CASES[case]
    path = write(text)
    res = run_spm("validate", path)
    assert res.code == 2, res.out + res.err
    assert "Traceback" not in res.err
    line = marked_line(text) if "#!" in text else None
    hits = [ln for ln in res.err.splitlines() if message in ln]
    assert hits, f"expected {message!r} in:\n{res.err}"
    if case == "yaml_syntax_error":
        assert hits[0].startswith(f"{path}:"), hits[0]
        return
    assert hits[0].startswith(f"{path}:{line}:"), f"expected line {line}: {hits[0]}"
    assert ": error: " in hits[0]


def test_all_errors_are_reported_not_only_the_first(write):
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - id: a
                type: retractoin
                arm: psm2
              - id: b
                type: sequence
                arm: psm9
                primitives: [{open_jaw: {angle_dg: 40}}]
        """
    )
    res = run_spm("validate", write(text), "--json")
    assert res.code == 2
    doc = res.json()
    assert doc["valid"] is False
    messages = [e["message"] for e in doc["errors"]]
    assert any("retractoin" in m for m in messages)
    assert any("psm9" in m for m in messages)
    assert any("angle_dg" in m and "angle_deg" in m for m in messages)
    for e in doc["errors"]:
        assert set(e) == {"file", "line", "column", "loc", "message"}
        assert e["line"] > 0


def test_json_loc_is_the_document_path(write):
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - id: a
                performed_by: surgeon
          - id: q
            subtasks:
              - id: b
                type: retraction
                arm: psm2
                params: {grasp_point_mm: [10, -5, -120], pull_mm: [0, 12, 8], distance_mm: 3}
        """
    )
    doc = run_spm("validate", write(text), "--json").json()
    assert [e["loc"] for e in doc["errors"]] == ["procedure.phases[1].subtasks[0].params.distance_mm"]


def test_use_cycle_points_at_the_use_line(write):
    write("spm: 1\nsubtasks:\n  - id: x\n    use: b.yaml#y  #!\n", "lib/a.yaml")
    write("spm: 1\nsubtasks:\n  - id: y\n    use: a.yaml#x\n", "lib/b.yaml")
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - use: lib/a.yaml#x
        """
    )
    path = write(text)
    res = run_spm("validate", path)
    assert res.code == 2
    cycle = [ln for ln in res.err.splitlines() if "'use' cycle" in ln]
    assert cycle, res.err
    assert "a.yaml#x" in cycle[0] and "b.yaml#y" in cycle[0]
    assert ":4:" in cycle[0]  # the use line that closes the cycle, in lib/a.yaml


def test_use_missing_file_and_id(write):
    write("spm: 1\nsubtasks:\n  - id: x\n    performed_by: surgeon\n", "lib/a.yaml")
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - use: lib/nothere.yaml#x
              - use: lib/a.yaml#z
        """
    )
    path = write(text)
    res = run_spm("validate", path)
    assert res.code == 2
    lines = res.err.splitlines()
    assert any(f"{path}:7:" in ln and "no such file" in ln for ln in lines), res.err
    assert any(f"{path}:8:" in ln and "has no subtask with id 'z'" in ln for ln in lines), res.err


def test_missing_file_is_a_clear_error():
    res = run_spm("validate", "no/such/workflow.yaml")
    assert res.code == 2
    assert "no/such/workflow.yaml" in res.err and "no such file" in res.err
    assert "Traceback" not in res.err


def test_safe_pose_outside_the_workspace_is_an_error(write):
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks: [{id: a, performed_by: surgeon}]
        """
    ).replace("      safe_pose: {position_mm: [0, 0, -40]}\n    psm2:", "      safe_pose: {position_mm: [0, 0, -10]}  #!\n    psm2:")
    path = write(text)
    res = run_spm("validate", path)
    assert res.code == 2
    assert any(ln.startswith(f"{path}:{marked_line(text)}:") and "safe pose must be inside the workspace" in ln for ln in res.err.splitlines()), res.err


def test_items_that_are_not_mappings_are_each_reported_once_at_their_line(write):
    text = workflow(
        """
        id: proc
        phases:
          - just_a_phase_name
          - id: p
            subtasks:
              - 42
              - id: a
                type: sequence
                arm: psm1
                primitives:
                  - open_the_jaws
                  - open_jaw: {angle_deg: 40}
        """
    )
    path = write(text)
    doc = run_spm("validate", path, "--json").json()
    found = [(e["line"], e["loc"], e["message"]) for e in doc["errors"]]
    lines = text.splitlines()
    at = {word: next(i for i, ln in enumerate(lines, start=1) if word in ln) for word in ("just_a_phase_name", "42", "open_the_jaws")}
    assert found == [
        (at["just_a_phase_name"], "procedure.phases[0]", "Input should be a valid dictionary, got 'just_a_phase_name'"),
        (at["42"], "procedure.phases[1].subtasks[0]", "Input should be a valid dictionary, got 42"),
        (
            at["open_the_jaws"],
            "procedure.phases[1].subtasks[1].primitives[0]",
            "each primitive is a mapping with one key, the primitive's name (e.g. '- open_jaw: {angle_deg: 40}')",
        ),
    ], found


def _phases_with_plan_errors(n: int) -> str:
    """A workflow of ``n`` phases, each a psm1 sequence with a move over the speed limit and a
    waypoint beyond the insertion range: plan errors in every phase."""
    phases = "".join(f"""
    - id: phase_{i}
      subtasks:
        - id: probe_{i}
          type: sequence
          arm: psm1
          primitives:
            - move_to: {{position_mm: [0, {i}, -110], speed_mm_s: 10}}
            - move_to: {{position_mm: [0, 10, -100], speed_mm_s: {100 + i}}}
            - move_to: {{position_mm: [0, 0, -{260 + i}], speed_mm_s: 10}}
            - retreat: {{}}""" for i in range(n))
    return f"""spm: 1
procedure:
  id: many_phases
  phases:{phases}
setup:
  backend: dry-run
  arms:
    psm1:
      tool: large_needle_driver
      workspace: {{yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [25, 200]}}
      speed_limits: {{linear_mm_s: 30, jaw_deg_s: 90}}
      safe_pose: {{position_mm: [0, 0, -40], jaw_deg: 0}}
"""


def test_plan_checks_flushed_between_phases_report_what_one_flush_at_the_end_does(tmp_path, monkeypatch):
    """Validation checks queued plans between phases once FLUSH_STEPS steps wait (a long workflow's
    plans are freed as it goes): flushing after every phase or only at the end gives the same
    diagnostics, at the same places, in the same order."""
    import spm.plan.validate as validate_module

    path = tmp_path / "many.yaml"
    path.write_text(_phases_with_plan_errors(8))
    found = {}
    for flush_steps in (1, 10**9):
        monkeypatch.setattr(validate_module, "FLUSH_STEPS", flush_steps)
        with pytest.raises(WorkflowError) as exc:
            validate_module.validate_file(path)
        found[flush_steps] = [str(d) for d in exc.value.diagnostics]
    assert found[1] == found[10**9]
    assert sum("exceeds the limit 30.0 mm/s" in d for d in found[1]) == 8, found[1]
    assert all(any(f"phases[{i}]" in d for d in found[1]) for i in range(8))
