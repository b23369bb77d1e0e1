"""Plain primitive params are validated once per distinct value, and only equal ones share."""

from __future__ import annotations

import math

import pydantic
import pytest
from conftest import workflow

from spm.diagnostics import WorkflowError
from spm.plan.validate import validate_file


def _calls(write, primitives: str):
    text = workflow(
        """
        id: proc
        phases:
          - id: p
            subtasks:
              - id: a
                type: sequence
                arm: psm1
                primitives:
        """.rstrip(" ")
        + "".join(f"                  - {line}\n" for line in primitives.strip().splitlines())
    )
    return validate_file(write(text)), text


def test_equal_plain_params_share_one_validated_object(write):
    wf, _ = _calls(write, "open_jaw: {angle_deg: 40}\nclose_jaw: {}\nopen_jaw: {angle_deg: 40}\nclose_jaw:\nmove_to: {position_mm: [0, 0, -100]}\nmove_to: {position_mm: [0, 0, -100]}")
    calls = next(wf.subtasks()).plan
    assert calls[0].params is calls[2].params and calls[1].params is calls[3].params
    assert calls[4].params is not calls[5].params  # lists are not plain: validated each time
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        calls[0].params.angle_deg = 45  # frozen: sharing is safe


def test_params_that_compare_equal_but_validate_differently_are_not_shared(write):
    wf, _ = _calls(write, "close_jaw: {angle_deg: 0.0}\nclose_jaw: {angle_deg: -0.0}\nopen_jaw: {angle_deg: 40}\nopen_jaw: {angle_deg: 40.0}")
    calls = next(wf.subtasks()).plan
    assert math.copysign(1.0, calls[0].params.angle_deg) == 1.0 and math.copysign(1.0, calls[1].params.angle_deg) == -1.0
    assert calls[2].params is not calls[3].params


def test_a_cached_value_does_not_hide_a_bad_one_that_equals_it(write):
    """``true == 1`` in Python, but strict validation refuses a boolean duration: the error is
    reported at its own line although ``duration_s: 1`` was validated before it."""
    with pytest.raises(WorkflowError) as caught:
        _calls(write, "hold: {duration_s: 1}\nhold: {duration_s: true}\nhold: {duration_s: true}")
    errors = caught.value.diagnostics
    assert [e.loc for e in errors] == [
        "procedure.phases[0].subtasks[0].primitives[1].hold.duration_s",
        "procedure.phases[0].subtasks[0].primitives[2].hold.duration_s",
    ]
    assert errors[0].line + 1 == errors[1].line
