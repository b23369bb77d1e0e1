"""Whether a surgeon hand-over waits for the operator is a property of the run: a backend that
drives real hardware asks (the dVRK, also against ``spm dvrk-sim``), unless ``spm run --yes``; a
simulator does not, unless ``--ask``. The reason is recorded with each hand-over."""

from __future__ import annotations

import json

import pytest
from conftest import SETUP, events, run_spm, workflow

from spm.backend import BackendPlugin, Capability
from spm.hookspecs import hookimpl
from spm.model.workflow import StrictModel
from spm.plan.validate import validate_file
from spm.plugins import build_registry, new_plugin_manager
from spm.run.engine import Engine
from spm.run.handover import HandOvers

ONE_HAND_OVER = """
id: proc
phases:
  - id: p
    subtasks:
      - id: look
        name: Look at the field
        performed_by: surgeon
"""


def _end(out, subtask: str) -> dict:
    return next(e for e in events(out) if e["type"] == "subtask_end" and e["subtask"] == subtask)


def test_a_simulator_does_not_ask_and_says_why(write, tmp_path):
    out = tmp_path / "run"
    res = run_spm("run", write(workflow(ONE_HAND_OVER)), "--out", out)
    assert res.code == 0, res.err
    end = _end(out, "look")
    assert end["status"] == "succeeded"
    assert end["reason"] == "performed by the surgeon (confirmation skipped: the dry-run backend is a simulator, no surgeon is there)"
    backend = next(e for e in events(out) if e["type"] == "backend")
    assert backend["drives_hardware"] is False and backend["hand_overs"] == {"confirm": False, "why": "the dry-run backend is a simulator, no surgeon is there"}


def test_ask_on_a_simulator_without_a_terminal_aborts_the_hand_over(write, tmp_path):
    out = tmp_path / "run"
    res = run_spm("run", write(workflow(ONE_HAND_OVER)), "--out", out, "--ask")
    assert res.code == 1, res.out + res.err
    assert "hand-over 'look' needs the operator's confirmation and there is no terminal to ask on" in res.err and "--yes" in res.err
    end = _end(out, "look")
    assert end["status"] == "aborted" and end["reason"] == "the operator did not confirm the hand-over (--ask given)"
    assert run_spm("run", write(workflow(ONE_HAND_OVER), "w2.yaml"), "--yes", "--ask").code == 2  # one or the other


def test_the_help_says_what_yes_does():
    res = run_spm("run", "--help")
    text = " ".join(res.out.split())
    assert "do not ask the operator to confirm surgeon hand-overs" in text
    assert "A backend that drives real hardware (dvrk, also against spm dvrk-sim) asks at every hand-over without it" in text


def _registry_with_hardware_backend():
    """The dry run's arms and camera, declared (as a plugin that forgets to say otherwise) real hardware."""
    from spm_builtins.backends.dryrun.plugin import DryRunBackend

    class Rig(BackendPlugin):
        name = "rig"
        summary = "a robot, as far as spm knows"
        Options = StrictModel
        capabilities = frozenset({Capability.CARTESIAN, Capability.JAW})

        def create(self, setup, options, seed, scene):
            from spm_builtins.backends.dryrun.options import DryRunOptions

            return DryRunBackend(setup, DryRunOptions(), seed, None)

    module = type(json)("rig_plugin")
    module.spm_register_backends = hookimpl(lambda register: register(Rig()))
    pm = new_plugin_manager(load_entry_points=False)
    pm.register(module, name="rig_plugin")
    return build_registry(pm)


def test_real_hardware_asks_by_default_and_yes_skips(tmp_path):
    assert BackendPlugin.drives_hardware is True  # a plugin that does not say is treated as a robot
    registry = _registry_with_hardware_backend()
    path = tmp_path / "w.yaml"
    path.write_text(workflow(ONE_HAND_OVER, SETUP.replace("backend: dry-run", "backend: rig")))
    wf = validate_file(path, registry=registry)
    asked = []
    result = Engine(wf, tmp_path / "asked", confirm=lambda sub: asked.append(sub.id) or True).run()
    assert asked == ["look"] and result.exit_code == 0
    assert _end(tmp_path / "asked", "look")["reason"] == "performed by the surgeon (confirmed by the operator: the rig backend drives real hardware)"
    # nobody to ask: the hand-over is not done
    result = Engine(wf, tmp_path / "nobody").run()
    assert result.exit_code == 1 and result.results[0].status == "aborted"
    assert result.results[0].reason == "the hand-over needs the operator's confirmation (the rig backend drives real hardware) and nobody can be asked"
    # the operator said --yes
    yes = HandOvers.for_backend(registry.backend("rig"), operator=False)
    result = Engine(wf, tmp_path / "yes", hand_overs=yes, confirm=lambda sub: pytest.fail("asked despite --yes")).run()
    assert result.exit_code == 0
    assert _end(tmp_path / "yes", "look")["reason"] == "performed by the surgeon (confirmation skipped: --yes given; the rig backend drives real hardware)"


def test_the_dvrk_asks_also_against_its_simulator(tmp_path):
    """``spm run --backend dvrk`` against ``spm dvrk-sim`` (ROS uses simulated time): without a
    terminal and without --yes the hand-over is not done; with --yes it is, and the record says so."""
    from dvrk_support import Master, Sim, require_ros
    from dvrk_support import run_spm as run_spm_ros

    require_ros()
    master = Master(tmp_path)
    try:
        sim = Sim(master, "--arms", "PSM1,PSM2", "--rate", "5", "--nice", "0", log_dir=tmp_path)
        try:
            setup = SETUP.replace("backend: dry-run", "backend: dvrk").replace("  cameras:\n    stereo: {image_size_px: [320, 240], focal_px: 400, baseline_mm: 5}\n", "")
            path = tmp_path / "w.yaml"
            path.write_text(workflow(ONE_HAND_OVER, setup + "  backends:\n    dvrk: {watchdog_max_age_s: 0.25, nice: 0}\n"))
            res = run_spm_ros(master, "run", path, "--out", tmp_path / "asked")
            assert res.code == 1, res.out + res.err
            assert "needs the operator's confirmation and there is no terminal to ask on" in res.err
            end = _end(tmp_path / "asked", "look")
            assert end["status"] == "aborted" and end["reason"] == "the operator did not confirm the hand-over (the dvrk backend drives real hardware)"
            backend = next(e for e in events(tmp_path / "asked") if e["type"] == "backend")
            assert "simulated-time" in backend["capabilities"] and backend["drives_hardware"] is True
            res = run_spm_ros(master, "run", path, "--out", tmp_path / "yes", "--yes")
            assert res.code == 0, res.out + res.err
            assert _end(tmp_path / "yes", "look")["reason"] == "performed by the surgeon (confirmation skipped: --yes given; the dvrk backend drives real hardware)"
        finally:
            assert sim.stop() == 0, sim.log()
    finally:
        master.stop()
