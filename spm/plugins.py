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
from spm.registry import Registry, RegistryError

DEFAULT_PLUGINS = (
    "primitives.plugin",
    "backends.dryrun.plugin",
    "backends.dvrk.plugin",
    "backends.pybullet.plugin",
    "subtasks.retraction.plugin",
    "subtasks.sequence.plugin",
    "spm.perception.plugin",
    "spm.sweep.functions",
    "backends.phantom_sweep",
)
"""Built-in plugins, imported by name so that the core never imports a concrete component."""

ENTRY_POINT_GROUP = "spm"

_HOOKS = {
    "subtask": "spm_register_subtasks",
    "primitive": "spm_register_primitives",
    "backend": "spm_register_backends",
    "perception": "spm_register_perception",
    "command": "spm_register_commands",
    "sweep_function": "spm_register_sweep_functions",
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


class PluginManager(pluggy.PluginManager):
    """pluggy's manager, remembering the distribution of each plugin loaded from an entry point."""

    def __init__(self) -> None:
        super().__init__("spm")
        self.distributions: dict[str, tuple[str, str]] = {}
        """plugin name -> (distribution name, version)"""


def new_plugin_manager(load_entry_points: bool | None = None) -> PluginManager:
    pm = PluginManager()
    pm.add_hookspecs(hookspecs)
    for module_name in DEFAULT_PLUGINS:
        pm.register(importlib.import_module(module_name), name=module_name)
    if load_entry_points is None:
        load_entry_points = not autoload_disabled()
    if load_entry_points:
        _load_entry_points(pm)
    return pm


def _load_entry_points(pm: PluginManager) -> None:
    """``load_setuptools_entrypoints``, but a plugin that fails to load is named in the error."""
    for dist in list(importlib.metadata.distributions()):
        for ep in dist.entry_points:
            if ep.group != ENTRY_POINT_GROUP or pm.get_plugin(ep.name) or pm.is_blocked(ep.name):
                continue
            where = f"plugin '{ep.name}' ({ep.value}) from {dist.metadata['name']} {dist.version}"
            try:
                plugin = ep.load()
                pm.register(plugin, name=ep.name)
            except pluggy.PluginValidationError as exc:
                raise RegistryError(f"{where} does not match the hook specs: {exc}") from None
            except Exception as exc:  # noqa: BLE001 - name the culprit, whatever it raised
                raise RegistryError(
                    f"{where} failed to load: {type(exc).__name__}: {exc} "
                    "(uninstall it, or set SPM_DISABLE_PLUGIN_AUTOLOAD=1 to load the built-ins only)"
                ) from None
            pm.distributions[ep.name] = (dist.metadata["name"], dist.version)


def plugin_infos(pm: pluggy.PluginManager) -> list[PluginInfo]:
    dists = getattr(pm, "distributions", {})
    out = []
    for name, _plugin in pm.list_name_plugin():
        dist, version = dists.get(name, (None, None))
        out.append(PluginInfo(name, dist, version))
    return out


def build_registry(pm: pluggy.PluginManager) -> Registry:
    """Call every registration hook, plugin by plugin, so each entry knows its plugin."""
    registry = Registry()
    for kind, hook_name in _HOOKS.items():
        hook = getattr(pm.hook, hook_name)
        for impl in hook.get_hookimpls():
            if impl.hookwrapper or impl.wrapper:
                raise RegistryError(f"plugin {impl.plugin_name!r}: {hook_name} takes no wrappers; register components directly")

            def register(component: object, _kind: str = kind, _plugin: str = impl.plugin_name) -> None:
                if _kind == "subtask":
                    _check_machine(component, _plugin)
                registry.add(_kind, component, _plugin)

            try:
                impl.function(register=register)
            except RegistryError:
                raise
            except Exception as exc:  # noqa: BLE001
                raise RegistryError(f"plugin {impl.plugin_name!r} failed in {hook_name}: {type(exc).__name__}: {exc}") from None
    return registry


def _check_machine(plugin: object, plugin_name: str) -> None:
    """A subtask whose state machine breaks the contract is refused at registration, not at run time."""
    from spm.machine import contract_problems

    problems = contract_problems(plugin)  # type: ignore[arg-type]
    if problems:
        name = getattr(plugin, "name", type(plugin).__name__)
        raise RegistryError(f"plugin {plugin_name!r}: subtask {name!r}: " + "; ".join(problems))


@lru_cache(maxsize=2)
def _cached(load_entry_points: bool) -> tuple[PluginManager, Registry]:
    pm = new_plugin_manager(load_entry_points)
    return pm, build_registry(pm)


def load(load_entry_points: bool | None = None) -> tuple[PluginManager, Registry]:
    """The plugin manager and the registry built from it (cached per process)."""
    if load_entry_points is None:
        load_entry_points = not autoload_disabled()
    return _cached(load_entry_points)


def get_registry() -> Registry:
    return load()[1]
