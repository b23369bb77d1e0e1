"""The subtask contract: what a plugin author can get wrong, and that every mistake either is refused
at registration or ends the subtask through its safe stop with a complete record.

Each plugin here is registered inline through the real hooks and run by the real engine on the dry
run: the arm first moves away from its safe pose, then the handler misbehaves.
"""

from __future__ import annotations

import json
import types
from typing import Literal

import pytest
from conftest import events, workflow

from spm.hookspecs import hookimpl
from spm.model.workflow import StrictModel
from spm.plan.validate import validate_file
from spm.plugins import build_registry, new_plugin_manager
from spm.plugins.registry import RegistryError
from spm.run.engine import Engine
from spm.subtask import Refusal, SubtaskPlugin, SubtaskRun

SAFE_POSE_MM = [0.0, 0.0, -40.0]  # psm1's safe pose in conftest.SETUP


class NoParams(StrictModel):
    pass


def _plugin(run_class: type[SubtaskRun], states: list[str], transitions: list[dict], name: str = "probe") -> SubtaskPlugin:
    """A subtask plugin that moves psm1 off its safe pose (its static plan), then runs ``run_class``."""

    class Probe(SubtaskPlugin):
        """A test subtask."""

        summary = "a subtask that misbehaves on purpose"
        Params = NoParams

        def static_plan(self, ctx):
            return [ctx.call("move_to", position_mm=[0, 0, -110], speed_mm_s=20)]

    Probe.name = name
    Probe.states = states
    Probe.transitions = transitions
    Probe.initial = states[0]
    Probe.run_class = run_class
    return Probe()


def _registry(*plugins: SubtaskPlugin):
    module = types.ModuleType("contract_probe")

    def spm_register_subtasks(register):
        for plugin in plugins:
            register(plugin)

    module.spm_register_subtasks = hookimpl(spm_register_subtasks)
    pm = new_plugin_manager(load_entry_points=False)
    pm.register(module, name="contract_probe")
    return build_registry(pm)


def _run(tmp_path, plugin: SubtaskPlugin):
    path = tmp_path / "w.yaml"
    path.write_text(
        workflow(
            f"""
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: probe_it
                    type: {plugin.name}
                    arm: psm1
                  - id: after_it
                    type: sequence
                    arm: psm1
                    primitives:
                      - retreat: {{speed_mm_s: 20}}
            """
        )
    )
    out = tmp_path / "run"
    result = Engine(validate_file(path, registry=_registry(plugin)), out).run()
    return result, events(out), json.loads((out / "summary.json").read_text())


def _moved_then(action):
    """A run class whose ``go`` state moves the arm, then whose ``act`` state calls ``action(self)``."""

    class Run(SubtaskRun):
        def do_go(self) -> Literal["moved"]:
            self.ctx.execute(self.ctx.plan[0])
            return "moved"

        def do_act(self) -> str:
            return action(self)

    return Run


STATES = ["go", "act"]
TRANSITIONS = [
    {"trigger": "moved", "source": "go", "dest": "act"},
    {"trigger": "finished", "source": "act", "dest": "done"},
    {"trigger": "again", "source": "act", "dest": "act"},
]


def _assert_ended_safely(evs: list[dict], summary: dict, status: str, terminal: str) -> dict:
    """Through safe_stop into ``terminal``, psm1 back at its safe pose, the summary complete."""
    states = [e["state"] for e in evs if e["type"] == "state" and e.get("subtask") == "probe_it"]
    assert "safe_stop" in states and states[-1] == terminal
    stops = [e for e in evs if e["type"] == "safe_stop" and e["arm"] == "psm1"]
    assert stops and not stops[0].get("already_safe")
    last_pose = [e for e in evs if e["type"] == "measured" and e.get("arm") == "psm1" and "pose" in e][-1]
    assert last_pose["pose"]["position_mm"] == pytest.approx(SAFE_POSE_MM, abs=0.5)
    by_id = {s["id"]: s for s in summary["subtasks"]}
    assert by_id["probe_it"]["status"] == status
    assert by_id["after_it"]["status"] == "skipped"
    assert summary["status"] == status
    assert evs[-1]["type"] == "run_end"
    return by_id["probe_it"]


def test_returning_an_engine_trigger_fails_at_once_and_says_to_raise(tmp_path):
    """The reproduced misuse: ``return "refuse"`` spun for 100,000 ticks; now it stops at once."""
    plugin = _plugin(_moved_then(lambda run: "refuse"), STATES, TRANSITIONS)
    result, evs, summary = _run(tmp_path, plugin)
    assert result.exit_code == 1
    probe = _assert_ended_safely(evs, summary, "failed", "fault")
    assert "returned 'refuse'" in probe["reason"] and "Refusal(reason)" in probe["reason"]
    assert len(evs) < 60


def test_an_unknown_trigger_goes_through_the_safety_tail(tmp_path):
    """``return "finshed"`` used to escape the per-subtask net as an internal error with no summary."""
    plugin = _plugin(_moved_then(lambda run: "finshed"), STATES, TRANSITIONS)
    result, evs, summary = _run(tmp_path, plugin)
    probe = _assert_ended_safely(evs, summary, "failed", "fault")
    assert "'finshed'" in probe["reason"] and "again, finished" in probe["reason"]
    assert "internal error" not in (summary["reason"] or "")


def test_a_handler_returning_none_is_named(tmp_path):
    plugin = _plugin(_moved_then(lambda run: None), STATES, TRANSITIONS)
    _, evs, summary = _run(tmp_path, plugin)
    probe = _assert_ended_safely(evs, summary, "failed", "fault")
    assert "do_act() returned None" in probe["reason"]


def test_raising_refusal_is_the_documented_way_to_refuse(tmp_path):
    def refuse(run):
        raise Refusal("the texture is too weak to trust")

    plugin = _plugin(_moved_then(refuse), STATES, TRANSITIONS)
    result, evs, summary = _run(tmp_path, plugin)
    assert result.exit_code == 1
    probe = _assert_ended_safely(evs, summary, "refused", "refused")
    assert probe["reason"] == "the texture is too weak to trust"


def test_a_machine_that_spins_without_acting_fails_after_a_small_bound(tmp_path):
    plugin = _plugin(_moved_then(lambda run: "again"), STATES, TRANSITIONS)
    _, evs, summary = _run(tmp_path, plugin)
    probe = _assert_ended_safely(evs, summary, "failed", "fault")
    assert "act --again--> act" in probe["reason"]
    assert sum(e["type"] == "state" for e in evs) < 80


def test_a_machine_cycling_between_two_states_is_named(tmp_path):
    class Run(SubtaskRun):
        def do_go(self) -> Literal["moved", "ping"]:
            if not getattr(self, "_has_moved", False):
                self._has_moved = True
                self.ctx.execute(self.ctx.plan[0])
                return "moved"
            return "ping"

        def do_act(self) -> Literal["pong"]:
            return "pong"

    transitions = [
        {"trigger": "moved", "source": "go", "dest": "act"},
        {"trigger": "pong", "source": "act", "dest": "go"},
        {"trigger": "ping", "source": "go", "dest": "act"},
        {"trigger": "finished", "source": "act", "dest": "done"},
    ]
    _, evs, summary = _run(tmp_path, _plugin(Run, STATES, transitions))
    probe = _assert_ended_safely(evs, summary, "failed", "fault")
    assert "--pong--> go --ping--> act" in probe["reason"]


def test_a_handler_that_waits_on_the_clock_is_not_a_stall(tmp_path):
    """Polling with a sleep is legitimate: 80 ticks (over the stall bound) that each wait 50 ms."""

    def poll(run):
        run.polls = getattr(run, "polls", 0) + 1
        run.ctx.clock.sleep(0.05)
        return "finished" if run.polls >= 80 else "again"

    result, evs, summary = _run(tmp_path, _plugin(_moved_then(poll), STATES, TRANSITIONS))
    assert result.exit_code == 0, summary
    assert summary["status"] == "succeeded"


def test_a_condition_that_raises_fails_the_subtask_safely(tmp_path):
    class Run(SubtaskRun):
        def do_go(self) -> Literal["moved"]:
            self.ctx.execute(self.ctx.plan[0])
            return "moved"

        def do_act(self) -> Literal["finished"]:
            return "finished"

        def ready(self) -> bool:
            raise ValueError("no idea")

    transitions = [
        {"trigger": "moved", "source": "go", "dest": "act"},
        {"trigger": "finished", "source": "act", "dest": "done", "conditions": "ready"},
    ]
    _, evs, summary = _run(tmp_path, _plugin(Run, STATES, transitions))
    probe = _assert_ended_safely(evs, summary, "failed", "fault")
    assert "firing 'finished' from state 'act' raised ValueError('no idea')" in probe["reason"]


class _Plain(SubtaskRun):
    def do_go(self) -> Literal["moved"]:
        return "moved"

    def do_act(self) -> Literal["finished", "again"]:
        return "finished"


@pytest.mark.parametrize(
    "states, transitions, run_class, expected",
    [
        (["go", "act", "wait"], TRANSITIONS, _Plain, "state 'wait' has no handler: Run.do_wait()"),
        (STATES, TRANSITIONS[:1] + TRANSITIONS[2:], _Plain, "do_act may return 'finished', which is not a trigger from state 'act'"),
        (STATES, TRANSITIONS + [{"trigger": "give_up", "source": "act", "dest": "fault"}], _Plain, "goes straight to 'fault', skipping the safe stop"),
        (STATES, TRANSITIONS + [{"trigger": "refuse", "source": "act", "dest": "go"}], _Plain, "uses the engine's trigger 'refuse'"),
        (STATES, TRANSITIONS + [{"trigger": "x", "source": "nowhere", "dest": "act"}], _Plain, "starts from 'nowhere', which is not a working state"),
        (STATES, TRANSITIONS + [{"trigger": "x", "source": "act", "dest": "elsewhere"}], _Plain, "goes to 'elsewhere', which is not a state"),
        (["go", "act", "safe_stop"], TRANSITIONS, _Plain, "declares the reserved state 'safe_stop'"),
        (STATES, [TRANSITIONS[0], TRANSITIONS[2]], _Plain, "no transition leads to 'done'"),
    ],
)
def test_registration_refuses_a_machine_that_breaks_the_contract(states, transitions, run_class, expected):
    if run_class is _Plain and "wait" in states:
        run_class = type("Run", (_Plain,), {})
    with pytest.raises(RegistryError) as info:
        _registry(_plugin(run_class, states, transitions, name="broken"))
    assert "plugin 'contract_probe': subtask 'broken'" in str(info.value)
    assert expected in str(info.value)


def test_registration_refuses_an_unreachable_state():
    class Run(_Plain):
        def do_orphan(self) -> Literal["finished"]:
            return "finished"

    with pytest.raises(RegistryError, match="state 'orphan' cannot be reached from the initial state 'go'"):
        _registry(_plugin(Run, ["go", "act", "orphan"], TRANSITIONS + [{"trigger": "finished", "source": "orphan", "dest": "done"}], name="broken"))


def test_the_builtin_subtasks_keep_the_contract():
    """Their handlers are annotated with the triggers they return, and the check passes on them."""
    from spm.plugins import get_registry
    from spm.run.machine import contract_problems, declared_triggers

    for name, plugin in get_registry().components("subtask").items():
        assert contract_problems(plugin) == [], name
        for state in plugin.states:
            assert declared_triggers(getattr(plugin.run_class, f"do_{state}")), f"{name}.do_{state} says nothing of its triggers"
