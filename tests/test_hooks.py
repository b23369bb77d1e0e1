"""Every hook is documented as a contract, documented in the README, and exercised by a test."""

import inspect
import json
import re
import types
from pathlib import Path

import pytest
from conftest import run_spm

from spm import hookspecs
from spm.hookspecs import hookimpl
from spm.plugins import DEFAULT_PLUGINS, build_registry, new_plugin_manager
from spm.plugins.registry import RegistryError

ROOT = Path(__file__).resolve().parents[1]
HOOKS = [name for name, fn in inspect.getmembers(hookspecs, inspect.isfunction) if name.startswith("spm_")]


def test_there_are_hooks():
    assert set(HOOKS) == {"spm_register_subtasks", "spm_register_primitives", "spm_register_backends", "spm_register_perception", "spm_register_commands", "spm_register_sweep_functions"}


def test_every_hook_has_a_contract_docstring():
    for name in HOOKS:
        doc = inspect.getdoc(getattr(hookspecs, name)) or ""
        assert "register(" in doc, name
        assert len(doc) > 200, name


def test_every_hook_is_documented_in_the_readme():
    readme = (ROOT / "README.md").read_text()
    for name in HOOKS:
        assert re.search(rf"`{name}\(register\)`", readme), f"{name} missing from README"


def test_every_hook_is_exercised_by_some_test():
    tests = "\n".join(p.read_text() for p in (ROOT / "tests").rglob("*.py") if p.name != "test_hooks.py")
    for name in HOOKS:
        assert name in tests, f"no test implements or calls {name}"


def test_builtins_register_through_the_hooks():
    registry = build_registry(new_plugin_manager(load_entry_points=False))
    assert registry.names("subtask") == ["blunt_dissection", "retraction", "sequence"]
    assert {"dry-run", "dvrk"} <= set(registry.names("backend"))
    assert {"move_to", "move_relative", "penetrate", "pull_out", "open_jaw", "close_jaw", "grasp", "release", "retreat", "hold"} <= set(
        registry.names("primitive")
    )
    assert registry.names("perception") == ["dissection_profile", "stereo_disparity"]
    assert registry.entries["subtask"]["blunt_dissection"].plugin == "spm_builtins.subtasks.blunt_dissection.plugin"
    assert "locate" in registry.names("command")
    for kind in ("subtask", "primitive", "backend", "perception"):
        for name in registry.names(kind):
            entry = registry.entries[kind][name]
            assert entry.plugin.split(".")[0] in ("spm_builtins", "spm")
            info = entry.component.describe()
            assert info["summary"] and info["params_schema"]["type"] == "object"


# --------------------------------------------------------------------------- blunt_dissection is a built-in


def test_the_demo_workflow_is_valid_with_the_builtins_alone():
    res = run_spm("validate", "workflows/cholecystectomy.yaml", env={"SPM_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert res.code == 0, res.err
    assert "dissect_calot_triangle: blunt_dissection on psm1" in res.out and "valid:" in res.out


def _fake_dist(site: Path, name: str, entry_points: str, module: tuple[str, str] | None = None) -> None:
    """An installed distribution ``name`` 1.2 (a dist-info on ``site``) with ``entry_points``."""
    info = site / f"{name.replace('-', '_')}-1.2.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.2\n")
    (info / "entry_points.txt").write_text(f"[spm]\n{entry_points}\n")
    if module is not None:
        (site / f"{module[0]}.py").write_text(module[1])


def test_an_entry_point_naming_a_builtin_loads_it_once(tmp_path):
    """An older install's metadata still advertising blunt_dissection as an entry point."""
    _fake_dist(tmp_path, "spm-old", "blunt_dissection = spm_builtins.subtasks.blunt_dissection.plugin")
    res = run_spm("plugins", "--json", env={"PYTHONPATH": str(tmp_path)})
    assert res.code == 0, res.err
    rows = {row["name"]: row for row in json.loads(res.out)}
    assert set(rows) == set(DEFAULT_PLUGINS)
    assert rows["spm_builtins.subtasks.blunt_dissection.plugin"]["registers"]["subtask"] == ["blunt_dissection"]
    assert run_spm("validate", "workflows/cholecystectomy.yaml", env={"PYTHONPATH": str(tmp_path)}).code == 0


# --------------------------------------------------------------------------- spm plugins: pluggy's distribution info


def test_plugins_names_the_distribution_pluggy_loaded_a_plugin_from(tmp_path):
    body = "from spm.hookspecs import hookimpl\n\n@hookimpl\ndef spm_register_primitives(register):\n    pass\n"
    _fake_dist(tmp_path, "spm-quiet", "quiet = spm_quiet_mod", ("spm_quiet_mod", body))
    res = run_spm("plugins", "--json", env={"PYTHONPATH": str(tmp_path)})
    assert res.code == 0, res.err
    rows = {row["name"]: row for row in json.loads(res.out)}
    quiet = rows["quiet"]
    assert (quiet["distribution"], quiet["version"], quiet["builtin"]) == ("spm-quiet", "1.2", False)
    assert quiet["hooks"] == ["spm_register_primitives"] and quiet["registers"] == {}
    assert rows["spm_builtins.subtasks.blunt_dissection.plugin"]["hooks"] == ["spm_register_commands", "spm_register_perception", "spm_register_subtasks"]
    assert "quiet (spm-quiet 1.2)" in run_spm("plugins", env={"PYTHONPATH": str(tmp_path)}).out


# --------------------------------------------------------------------------- pluggy calls the hooks


def _plugin(name: str, hook: str, fn, **opts) -> types.ModuleType:
    module = types.ModuleType(name)
    setattr(module, hook, hookimpl(**opts)(fn))
    return module


def _second_move_to(register):
    from spm_builtins.primitives.motion import MoveTo

    register(MoveTo())


@pytest.mark.parametrize(("opts", "first", "second"), [({"tryfirst": True}, "mine", "spm_builtins.primitives.plugin"), ({"trylast": True}, "spm_builtins.primitives.plugin", "mine")])
def test_pluggys_order_decides_which_plugin_registers_first(opts, first, second):
    pm = new_plugin_manager(load_entry_points=False, trace_hooks=False)
    pm.register(_plugin("mine", "spm_register_primitives", _second_move_to, **opts), name="mine")
    with pytest.raises(RegistryError, match=f"registered twice: by plugin '{first}' and by plugin '{second}'"):
        build_registry(pm)


def test_every_plugin_is_called_through_pluggy_with_its_own_register():
    pm = new_plugin_manager(load_entry_points=False, trace_hooks=False)
    calls = []
    pm.add_hookcall_monitoring(lambda hook, impls, kwargs: calls.append((hook, [i.plugin_name for i in impls], repr(kwargs["register"]))), lambda *a: None)
    build_registry(pm)
    subtasks = [c for c in calls if c[0] == "spm_register_subtasks"]
    assert [c[1] for c in subtasks] == [["spm_builtins.subtasks.blunt_dissection.plugin"], ["spm_builtins.subtasks.sequence.plugin"], ["spm_builtins.subtasks.retraction.plugin"]]
    assert subtasks[0][2] == "<register subtask for plugin 'spm_builtins.subtasks.blunt_dissection.plugin'>"
    assert {c[0] for c in calls} == set(h for h in dir(hookspecs) if h.startswith("spm_"))


def test_a_wrapper_on_a_registration_hook_is_refused():
    def wrap(register):
        return (yield)

    pm = new_plugin_manager(load_entry_points=False, trace_hooks=False)
    pm.register(_plugin("wrapping", "spm_register_subtasks", wrap, wrapper=True), name="wrapping")
    with pytest.raises(RegistryError, match="plugin 'wrapping': spm_register_subtasks takes no wrappers"):
        build_registry(pm)


def test_a_subtask_breaking_the_machine_contract_is_refused_through_the_hook():
    from spm_builtins.subtasks.retraction.plugin import Retraction

    class Broken(Retraction):
        name = "broken_machine"
        transitions = [*Retraction.transitions, {"trigger": "go", "source": "nowhere", "dest": "done"}]

    pm = new_plugin_manager(load_entry_points=False, trace_hooks=False)
    pm.register(_plugin("broken", "spm_register_subtasks", lambda register: register(Broken())), name="broken")
    with pytest.raises(RegistryError, match="plugin 'broken': subtask 'broken_machine': "):
        build_registry(pm)


# --------------------------------------------------------------------------- tracing


@pytest.mark.parametrize("how", ["env", "flag"])
def test_hook_calls_are_traced_to_stderr_on_request(how):
    args, env = (("plugins",), {"SPM_TRACE_HOOKS": "1"}) if how == "env" else (("--trace-hooks", "plugins"), {})
    res = run_spm(*args, env=env, unset=("SPM_TRACE_HOOKS",))
    assert res.code == 0, res.err
    assert "  spm_register_subtasks [hook]\n      register: <register subtask for plugin 'spm_builtins.subtasks.retraction.plugin'>\n" in res.err
    assert "finish spm_register_sweep_functions --> [] [hook]" in res.err
    assert "spm_builtins.subtasks.retraction.plugin (builtin)" in res.out  # the trace is on stderr only


def test_no_trace_unless_asked():
    res = run_spm("plugins", unset=("SPM_TRACE_HOOKS",))
    assert res.code == 0 and "[hook]" not in res.err and res.err == ""


# --------------------------------------------------------------------------- typing


@pytest.mark.slow
def test_a_type_checker_refuses_a_component_of_the_wrong_kind(tmp_path):
    """``register: Register[SubtaskPlugin]`` accepts a subtask and refuses a primitive (mypy, about 15 s of CPU)."""
    from mypy import api as mypy  # the test extra brings it (make lint runs it too): never skipped

    head = (
        "from spm_builtins.primitives.motion import MoveTo\n"
        "from spm.hookspecs import Register, hookimpl\n"
        "from spm.subtask import SubtaskPlugin\n"
        "from spm_builtins.subtasks.sequence.plugin import Sequence\n"
        "\n\n@hookimpl\n"
        "def spm_register_subtasks(register: Register[SubtaskPlugin]) -> None:\n"
    )
    (tmp_path / "good.py").write_text(head + "    register(Sequence())\n")
    (tmp_path / "bad.py").write_text(head + "    register(MoveTo())\n")
    out, err, code = mypy.run(["--no-incremental", "--follow-imports=silent", "--ignore-missing-imports", str(tmp_path / "good.py"), str(tmp_path / "bad.py")])
    assert code == 1, out + err
    assert 'bad.py:9: error: Argument 1 to "__call__" of "Register" has incompatible type "MoveTo"; expected "SubtaskPlugin"' in out
    assert "good.py" not in out
