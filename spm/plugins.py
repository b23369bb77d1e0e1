"""Loading plugins: the built-in defaults, then the ``spm`` entry-point group.

Set ``SPM_DISABLE_PLUGIN_AUTOLOAD=1`` to load the built-ins only (no entry points).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
from dataclasses import dataclass
from functools import lru_cache

import pluggy

from spm import hookspecs
from spm.registry import Registry

DEFAULT_PLUGINS = (
    "primitives.plugin",
    "backends.dryrun.plugin",
    "subtasks.retraction.plugin",
    "subtasks.sequence.plugin",
)
"""Built-in plugins, imported by name so that the core never imports a concrete component."""

ENTRY_POINT_GROUP = "spm"

_HOOKS = {
    "subtask": "spm_register_subtasks",
    "primitive": "spm_register_primitives",
    "backend": "spm_register_backends",
    "perception": "spm_register_perception",
}


@dataclass(frozen=True)
class PluginInfo:
    name: str
    distribution: str | None
    version: str | None

    @property
    def builtin(self) -> bool:
        return self.distribution is None


def autoload_disabled() -> bool:
    return os.environ.get("SPM_DISABLE_PLUGIN_AUTOLOAD", "") not in ("", "0")


def new_plugin_manager(load_entry_points: bool | None = None) -> pluggy.PluginManager:
    pm = pluggy.PluginManager("spm")
    pm.add_hookspecs(hookspecs)
    for module_name in DEFAULT_PLUGINS:
        pm.register(importlib.import_module(module_name), name=module_name)
    if load_entry_points is None:
        load_entry_points = not autoload_disabled()
    if load_entry_points:
        pm.load_setuptools_entrypoints(ENTRY_POINT_GROUP)
    return pm


def plugin_infos(pm: pluggy.PluginManager) -> list[PluginInfo]:
    dists = {id(plugin): dist for plugin, dist in pm.list_plugin_distinfo()}
    out = []
    for name, plugin in pm.list_name_plugin():
        dist = dists.get(id(plugin))
        if dist is not None:
            out.append(PluginInfo(name, dist.project_name, dist.version))
        else:
            out.append(PluginInfo(name, None, None))
    return out


def build_registry(pm: pluggy.PluginManager) -> Registry:
    """Call every registration hook, plugin by plugin, so each entry knows its plugin."""
    registry = Registry()
    for kind, hook_name in _HOOKS.items():
        hook = getattr(pm.hook, hook_name)
        for impl in hook.get_hookimpls():

            def register(component: object, _kind: str = kind, _plugin: str = impl.plugin_name) -> None:
                registry.add(_kind, component, _plugin)

            impl.function(register=register)
    return registry


@lru_cache(maxsize=2)
def _cached(load_entry_points: bool) -> tuple[pluggy.PluginManager, Registry]:
    pm = new_plugin_manager(load_entry_points)
    return pm, build_registry(pm)


def load(load_entry_points: bool | None = None) -> tuple[pluggy.PluginManager, Registry]:
    """The plugin manager and the registry built from it (cached per process)."""
    if load_entry_points is None:
        load_entry_points = not autoload_disabled()
    return _cached(load_entry_points)


def get_registry() -> Registry:
    return load()[1]
