"""``use:`` inside a library file resolves against that file; the shipped library phase works from
any folder; and ``spm validate``'s summary: ``-q`` and singular counts."""

from __future__ import annotations

import json
import os

from conftest import ROOT, SETUP, run_spm, workflow

from spm.plan.validate import validate_file

LIBRARY = ROOT / "workflows" / "lib" / "calot.yaml"


def _phase_from_library(tmp_path, with_: str = "") -> str:
    """A workflow in a folder of its own whose one phase is the shipped library phase."""
    rel = os.path.relpath(LIBRARY, tmp_path / "deep" / "er")
    return workflow(
        f"""
        id: proc
        phases:
          - use: {rel}#calot_triangle_dissection
        """
        + (f"    with: {with_}\n" if with_ else "")
    )


def test_the_shipped_library_phase_validates_from_another_folder(write, tmp_path):
    path = write(_phase_from_library(tmp_path, "{retract_gallbladder: {pull_mm: [0, 10, 6]}}"), "deep/er/workflow.yaml")
    wf = validate_file(path)
    (phase,) = wf.phases
    assert phase.id == "calot_triangle_dissection"
    assert [s.id for s in phase.subtasks] == ["identify_calot", "retract_gallbladder", "probe_tissue"]
    retract = phase.subtasks[1]
    assert list(retract.spec.params["pull_mm"]) == [0, 10, 6]  # the phase's 'with:' reached the nested subtask
    assert retract.spec.params["grasp_point_mm"] == [45, -15, -110]  # the rest from the library
    assert len(retract.plan) == 5 and len(phase.subtasks[2].plan) == 6


def test_the_shipped_library_phase_runs_on_the_dry_run(write, tmp_path):
    path = write(_phase_from_library(tmp_path), "deep/er/workflow.yaml")
    out = tmp_path / "run"
    res = run_spm("run", path, "--out", out, "-q", cwd=tmp_path)
    assert res.code == 0, res.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "succeeded"
    assert [(s["id"], s["status"]) for s in summary["subtasks"]] == [
        ("identify_calot", "succeeded"),
        ("retract_gallbladder", "succeeded"),
        ("probe_tissue", "succeeded"),
    ]


def test_a_use_path_is_relative_to_the_file_it_is_written_in(write):
    """lib/phases.yaml says 'pieces/p.yaml': that is lib/pieces/p.yaml, not pieces/p.yaml next
    to the workflow (which exists too, as a decoy)."""
    write("spm: 1\nsubtasks:\n  - id: x\n    name: the right one\n    performed_by: surgeon\n", "lib/pieces/p.yaml")
    write("spm: 1\nsubtasks:\n  - id: x\n    name: the wrong one\n    performed_by: surgeon\n", "pieces/p.yaml")
    write("spm: 1\nphases:\n  - id: ph\n    subtasks:\n      - use: pieces/p.yaml#x\n", "lib/phases.yaml")
    wf = validate_file(write(workflow("id: proc\nphases:\n  - use: lib/phases.yaml#ph\n")))
    assert [s.spec.name for s in wf.subtasks()] == ["the right one"]


def test_a_missing_nested_file_says_what_the_path_is_relative_to(write):
    write("spm: 1\nphases:\n  - id: ph\n    subtasks:\n      - use: lib/p.yaml#x\n", "lib/phases.yaml")
    path = write(workflow("id: proc\nphases:\n  - use: lib/phases.yaml#ph\n"))
    res = run_spm("validate", path)
    assert res.code == 2
    (line, summary) = res.err.splitlines()
    lib = path.parent / "lib"
    assert line.startswith(f"{lib / 'phases.yaml'}:5:14: error: ")
    assert f"no such file: lib/p.yaml (looked for {lib / 'lib' / 'p.yaml'}: a 'use' path is relative to the folder of the file it is written in, {lib}/)" in line
    assert summary == "1 error; nothing was run"  # nothing follows from it


def test_with_naming_no_subtask_lists_the_real_ids(write):
    write("spm: 1\nphases:\n  - id: ph\n    subtasks:\n      - {id: first, performed_by: surgeon}\n      - {id: second, performed_by: surgeon}\n", "lib/phases.yaml")
    path = write(workflow("id: proc\nphases:\n  - use: lib/phases.yaml#ph\n    with: {thrid: {}}\n"))
    doc = run_spm("validate", path, "--json").json()
    assert [e["message"] for e in doc["errors"]] == ["the phase has no subtask 'thrid' (known: first, second)"]


def test_summary_counts_are_singular_for_one_and_q_prints_only_the_verdict(write):
    one = write(workflow("id: proc\nphases:\n  - id: p\n    subtasks: [{id: a, performed_by: surgeon}]\n"), "one.yaml")
    two = write(
        workflow("id: proc\nphases:\n  - id: p\n    subtasks: [{id: a, performed_by: surgeon}]\n  - id: q\n    subtasks: [{id: b, performed_by: surgeon}, {id: c, performed_by: surgeon}]\n"),
        "two.yaml",
    )
    res = run_spm("validate", one)
    assert res.code == 0 and res.out.splitlines()[-1] == "valid: 1 phase, 1 subtask"
    assert res.out.startswith("procedure proc")
    for flag in ("-q", "--quiet"):
        res = run_spm("validate", flag, two)
        assert (res.code, res.out, res.err) == (0, "valid: 2 phases, 3 subtasks\n", "")
    res = run_spm("validate", "-q", one, "--json")
    assert res.json() == {"valid": True, "errors": [], "procedure": "proc", "phases": 1, "subtasks": 1}


def test_q_still_reports_errors(write):
    path = write(workflow("id: proc\nphases:\n  - id: p\n    subtasks: [{id: a, performed_by: robot}]\n", SETUP))
    res = run_spm("validate", "-q", path)
    assert res.code == 2 and res.out == ""
    assert res.err.splitlines()[-1] == "1 error; nothing was run"
