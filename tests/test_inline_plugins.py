"""Plugins registered in-process (no distribution): a perception component and a backend."""

import json
import types

from conftest import workflow

from spm.backend import BackendPlugin, Capability
from spm.hookspecs import hookimpl
from spm.model.workflow import StrictModel
from spm.perception import PerceptionPlugin, PerceptionResult
from spm.plan.validate import validate_file
from spm.plugins import build_registry, new_plugin_manager
from spm.run.engine import Engine


def _registry_with(name: str, **hooks):
    module = types.ModuleType(name)
    for hook_name, fn in hooks.items():
        setattr(module, hook_name, hookimpl(fn))
    pm = new_plugin_manager(load_entry_points=False)
    pm.register(module, name=name)
    return build_registry(pm)


def test_spm_register_perception_accepts_components():
    """The perception hook feeds the registry like the others (a component registered inline)."""
    class Brightness(PerceptionPlugin):
        name = "brightness"
        summary = "mean intensity of the left image"
        Params = StrictModel

        def process(self, frame, params):
            return PerceptionResult(self.name, 1.0, None, {"mean": float(frame.left.mean())})

    def spm_register_perception(register):
        register(Brightness())

    registry = _registry_with("inline_perception", spm_register_perception=spm_register_perception)
    assert registry.perception("brightness") is not None
    assert registry.entries["perception"]["brightness"].plugin == "inline_perception"


def test_spm_register_backends_adds_a_backend_the_engine_runs_on(tmp_path):
    """A backend from a plugin: validated options, selected with --backend, run by the engine."""
    from spm_builtins.backends.dryrun.plugin import DryRunBackend

    class SlowOptions(StrictModel):
        slowdown: float = 2.0

    class SlowBackend(DryRunBackend):
        name = "slow-sim"

        def __init__(self, setup, options, seed):
            from spm_builtins.backends.dryrun.options import DryRunOptions

            super().__init__(setup, DryRunOptions(control_period_s=0.5 * options.slowdown), seed, None)

    class Slow(BackendPlugin):
        name = "slow-sim"
        summary = "the dry run with a slow controller"
        Options = SlowOptions
        capabilities = frozenset({Capability.CARTESIAN, Capability.JAW, Capability.SIMULATED_TIME})
        drives_hardware = False

        def create(self, setup, options, seed, scene):
            return SlowBackend(setup, options, seed)

    def spm_register_backends(register):
        register(Slow())

    registry = _registry_with("slow_backend", spm_register_backends=spm_register_backends)
    path = tmp_path / "w.yaml"
    path.write_text(
        workflow(
            """
            id: proc
            phases:
              - id: p
                subtasks:
                  - id: probe_tissue
                    type: sequence
                    arm: psm1
                    primitives:
                      - move_to: {position_mm: [0, 0, -110], speed_mm_s: 10}
                      - penetrate: {depth_mm: 3, speed_mm_s: 2}
                      - open_jaw: {angle_deg: 45}
                      - pull_out: {distance_mm: 6, speed_mm_s: 5}
                      - close_jaw: {}
                      - retreat: {speed_mm_s: 20}
            """
        )
    )
    wf = validate_file(path, registry=registry, backend="slow-sim")
    assert wf.backend == "slow-sim" and wf.backend_options.slowdown == 2.0
    fast = Engine(validate_file(path, registry=registry), tmp_path / "a").run()
    slow = Engine(wf, tmp_path / "b").run()
    assert fast.exit_code == slow.exit_code == 0
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["backend"] == "slow-sim"
    fast_s = {r.id: r.duration_s for r in fast.results}
    slow_s = {r.id: r.duration_s for r in slow.results}
    assert slow_s["probe_tissue"] > fast_s["probe_tissue"] + 5 * 0.9  # 6 primitives, about 1 s more each
