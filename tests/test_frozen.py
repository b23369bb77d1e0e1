"""fast_init gives frozen dataclasses a faster __init__ and changes nothing else about them."""

import dataclasses
import inspect

import numpy as np
import pytest

from spm.frozen import fast_init
from spm.geometry import Pose
from spm.planning import ArmState, Dwell, JawMove, Move
from spm.primitive import PlanInput
from spm.subtask import PrimitiveCall


@dataclasses.dataclass(frozen=True)
class Plain:
    a: int
    b: str = "b"
    c: list = dataclasses.field(default_factory=list)


@fast_init
@dataclasses.dataclass(frozen=True)
class Fast:
    a: int
    b: str = "b"
    c: list = dataclasses.field(default_factory=list)


def test_same_signature_defaults_and_factories():
    assert [p.name for p in inspect.signature(Fast).parameters.values()] == ["a", "b", "c"]
    for args, kwargs in [((1,), {}), ((1, "x"), {}), ((), {"a": 1, "c": [2]}), ((1,), {"b": "y", "c": [3]})]:
        plain, fast = Plain(*args, **kwargs), Fast(*args, **kwargs)
        assert dataclasses.astuple(plain) == dataclasses.astuple(fast)
    assert Fast(1).c is not Fast(1).c  # a fresh default each time
    with pytest.raises(TypeError):
        Fast()
    with pytest.raises(TypeError):
        Fast(1, 2, 3, 4)


def test_still_frozen_comparable_hashable_and_replaceable():
    fast = Fast(1, "x", [1])
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.a = 2
    assert fast == Fast(1, "x", [1]) and fast != Fast(2, "x", [1])
    assert repr(fast) == "Fast(a=1, b='x', c=[1])"
    assert dataclasses.replace(fast, a=5) == Fast(5, "x", [1])
    call = PrimitiveCall("n", None, None, ("a",), None)
    assert hash(call) == hash(PrimitiveCall("n", None, None, ("a",), None))  # frozen + eq: hashed by value


def test_the_planning_value_classes():
    pose = Pose(np.zeros(3))
    assert np.array_equal(pose.rotation, np.eye(3))
    assert Move(pose, 0.01).label == "move" and JawMove(0.1, 1.0).label == "jaw" and not JawMove(0.1, 1.0).grasp
    assert Dwell(1.0).label == "hold" and ArmState(pose, 0.2).holding is None
    state = ArmState(pose, 0.2, "s")
    assert dataclasses.replace(state, jaw_rad=0.5) == ArmState(pose, 0.5, "s")
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.jaw_rad = 1.0
    given = PlanInput(state, None, "x")
    assert (given.state, given.limits, given.subtask_id) == (state, None, "x")
    call = PrimitiveCall("n", None, None, ("a",), None)
    assert call.name == "n" and call == PrimitiveCall("n", None, None, ("a",), None)


def test_refuses_what_it_cannot_keep_the_same():
    @dataclasses.dataclass
    class NotFrozen:
        a: int

    @dataclasses.dataclass(frozen=True)
    class WithPostInit:
        a: int

        def __post_init__(self):
            pass

    for cls in (NotFrozen, WithPostInit):
        with pytest.raises(TypeError):
            fast_init(cls)
