"""Every hook is documented as a contract, documented in the README, and exercised by a test."""

import inspect
import re
from pathlib import Path

from spm import hookspecs
from spm.plugins import build_registry, new_plugin_manager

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
    assert registry.names("subtask") == ["retraction", "sequence"]
    assert {"dry-run", "dvrk"} <= set(registry.names("backend"))
    assert {"move_to", "move_relative", "penetrate", "pull_out", "open_jaw", "close_jaw", "grasp", "release", "retreat", "hold"} <= set(
        registry.names("primitive")
    )
    assert registry.names("perception") == ["stereo_disparity"]
    for kind in ("subtask", "primitive", "backend", "perception"):
        for name in registry.names(kind):
            entry = registry.entries[kind][name]
            assert entry.plugin.split(".")[0] in ("primitives", "backends", "subtasks", "spm")
            info = entry.component.describe()
            assert info["summary"] and info["params_schema"]["type"] == "object"
