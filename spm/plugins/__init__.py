"""Loading plugins: the built-in defaults, then the ``spm`` entry-point group; the registry
built by pluggy calling their hooks.

Set ``SPM_DISABLE_PLUGIN_AUTOLOAD=1`` to load the built-ins only (no entry points), and
``SPM_TRACE_HOOKS=1`` (or ``spm --trace-hooks``) to print pluggy's trace of every hook call to
stderr.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache

import pluggy

from spm import hookspecs
from spm.plugins.registry import Registry, RegistryError

DEFAULT_PLUGINS = (
    "spm_builtins.primitives.plugin",
    "spm_builtins.backends.dryrun.plugin",
    "spm_builtins.backends.dvrk.plugin",
    "spm_builtins.backends.pybullet.plugin",
    "spm_builtins.subtasks.retraction.plugin",
    "spm_builtins.subtasks.sequence.plugin",
    "spm_builtins.subtasks.blunt_dissection.plugin",
    "spm.perception.plugin",
    "spm.sweep.functions",
    "spm_builtins.backends.phantom_sweep",
)
"""Built-in plugins, imported by name so that the core never imports a concrete component."""

ENTRY_POINT_GROUP = "spm"

HOOKS = {
    "subtask": "spm_register_subtasks",
    "primitive": "spm_register_primitives",
    "backend": "spm_register_backends",
    "perception": "spm_register_perception",
    "command": "spm_register_commands",
    "sweep_function": "spm_register_sweep_functions",
}
"""Registry kind -> the hook that registers it."""

_trace_requested = False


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


def request_hook_trace() -> None:
    """Trace the hook calls of every plugin manager made from now on (``spm --trace-hooks``)."""
    global _trace_requested
    _trace_requested = True


def hook_trace_requested() -> bool:
    """``SPM_TRACE_HOOKS`` set (not ``0``), or :func:`request_hook_trace` called."""
    return _trace_requested or os.environ.get("SPM_TRACE_HOOKS", "") not in ("", "0")


def new_plugin_manager(load_entry_points: bool | None = None, trace_hooks: bool | None = None) -> pluggy.PluginManager:
    """pluggy's manager with the hook specs, the built-ins and (unless autoload is disabled) the
    entry points of the ``spm`` group; its hook calls traced to stderr if ``trace_hooks`` (None:
    :func:`hook_trace_requested`)."""
    pm = pluggy.PluginManager("spm")
    pm.add_hookspecs(hookspecs)
    if trace_hooks if trace_hooks is not None else hook_trace_requested():
        pm.trace.root.setwriter(sys.stderr.write)
        pm.enable_tracing()
    for module_name in DEFAULT_PLUGINS:
        pm.register(importlib.import_module(module_name), name=module_name)
    if load_entry_points if load_entry_points is not None else not autoload_disabled():
        load_entry_points_naming_failures(pm)
    return pm


def load_entry_points_naming_failures(pm: pluggy.PluginManager) -> None:
    """pluggy's ``load_setuptools_entrypoints`` (which keeps each plugin's distribution for
    ``list_plugin_distinfo``), with a plugin that fails to load named in a :class:`RegistryError`.

    An entry point naming a plugin that is already registered under another name (a built-in
    still advertised by an older install's metadata, or two distributions pointing at one
    module) is skipped: the plugin is loaded once.
    """
    while True:
        try:
            pm.load_setuptools_entrypoints(ENTRY_POINT_GROUP)
            return
        except Exception as exc:  # name the culprit, whatever it raised
            dist, ep = _entry_point_being_loaded(pm)
            if dist is None or ep is None:
                raise
            if _already_registered(pm, ep):
                pm.set_blocked(ep.name)
                continue
            where = f"plugin '{ep.name}' ({ep.value}) from {dist.metadata['name']} {dist.version}"
            if isinstance(exc, pluggy.PluginValidationError):
                raise RegistryError(f"{where} does not match the hook specs: {exc}") from None
            raise RegistryError(
                f"{where} failed to load: {type(exc).__name__}: {exc} "
                "(uninstall it, or set SPM_DISABLE_PLUGIN_AUTOLOAD=1 to load the built-ins only)"
            ) from None


def _group_entry_points() -> Iterator[tuple[importlib.metadata.Distribution, importlib.metadata.EntryPoint]]:
    """Every entry point of the ``spm`` group, in the order pluggy loads them."""
    for dist in list(importlib.metadata.distributions()):
        for ep in dist.entry_points:
            if ep.group == ENTRY_POINT_GROUP:
                yield dist, ep


def _entry_point_being_loaded(pm: pluggy.PluginManager) -> tuple[importlib.metadata.Distribution | None, importlib.metadata.EntryPoint | None]:
    """The entry point pluggy failed on: it registers each plugin as soon as it is loaded, in the
    order of :func:`_group_entry_points`, so it is the first neither registered nor blocked."""
    for dist, ep in _group_entry_points():
        if not pm.has_plugin(ep.name) and not pm.is_blocked(ep.name):
            return dist, ep
    return None, None


def _already_registered(pm: pluggy.PluginManager, ep: importlib.metadata.EntryPoint) -> bool:
    """Whether ``ep`` names a plugin object registered under another name (loading it is cheap
    then: the module is imported already)."""
    module = ep.value.partition(":")[0].strip()
    if module not in sys.modules:
        return False
    try:
        return pm.is_registered(ep.load())
    except Exception:  # noqa: BLE001 - it does not load: not a plugin loaded already
        return False


def plugin_infos(pm: pluggy.PluginManager) -> list[PluginInfo]:
    """Every registered plugin with its distribution (pluggy's ``list_plugin_distinfo``: None
    for a built-in or a plugin registered in-process)."""
    dists = {id(plugin): dist for plugin, dist in pm.list_plugin_distinfo()}
    out = []
    for name, plugin in pm.list_name_plugin():
        if plugin is None:  # a blocked name
            continue
        dist = dists.get(id(plugin))
        out.append(PluginInfo(name, dist.project_name if dist else None, dist.version if dist else None))
    return out


class _Register:
    """The ``register`` one plugin's hook receives: adds each component to the registry as
    ``kind``, on behalf of ``plugin``. Its repr is what pluggy's trace shows."""

    __slots__ = ("_registry", "kind", "plugin")

    def __init__(self, registry: Registry, kind: str, plugin: str) -> None:
        self._registry = registry
        self.kind = kind
        self.plugin = plugin

    def __call__(self, component: object, /) -> None:
        if self.kind == "subtask":
            _check_machine(component, self.plugin)
        self._registry.add(self.kind, component, self.plugin)

    def __repr__(self) -> str:
        return f"<register {self.kind} for plugin {self.plugin!r}>"


def build_registry(pm: pluggy.PluginManager) -> Registry:
    """pluggy calls every registration hook, each plugin with its own ``register``, so each
    entry knows its plugin; an error names the plugin."""
    registry = Registry()
    for kind, hook_name in HOOKS.items():
        for _plugin, name, call in _hook_per_plugin(pm, hook_name):
            try:
                call(register=_Register(registry, kind, name))
            except RegistryError:
                raise
            except Exception as exc:  # noqa: BLE001 - name the plugin, whatever it raised
                raise RegistryError(f"plugin {name!r} failed in {hook_name}: {type(exc).__name__}: {exc}") from None
    return registry


def _hook_per_plugin(pm: pluggy.PluginManager, hook_name: str) -> Iterator[tuple[object, str, pluggy.HookCaller]]:
    """(plugin, its name, the hook caller of that plugin alone) for each plugin implementing the
    hook, in the order pluggy calls them (``tryfirst`` first, ``trylast`` last, else the last
    registered first). A wrapper is refused: a registration hook registers, it wraps nothing."""
    impls = getattr(pm.hook, hook_name).get_hookimpls()
    for impl in impls:
        if impl.hookwrapper or impl.wrapper:
            raise RegistryError(f"plugin {impl.plugin_name!r}: {hook_name} takes no wrappers; register components directly")
    plugins = [impl.plugin for impl in impls]
    seen: set[int] = set()
    for impl in reversed(impls):
        if id(impl.plugin) in seen:
            continue
        seen.add(id(impl.plugin))
        others = [plugin for plugin in plugins if plugin is not impl.plugin]
        yield impl.plugin, impl.plugin_name, pm.subset_hook_caller(hook_name, remove_plugins=others)


def _check_machine(plugin: object, plugin_name: str) -> None:
    """A subtask whose state machine breaks the contract is refused at registration, not at run time."""
    from spm.run.machine import contract_problems

    problems = contract_problems(plugin)  # type: ignore[arg-type]  # registered as a subtask: checked here whatever its class
    if problems:
        name = getattr(plugin, "name", type(plugin).__name__)
        raise RegistryError(f"plugin {plugin_name!r}: subtask {name!r}: " + "; ".join(problems))


@lru_cache(maxsize=4)
def _cached(load_entry_points: bool, trace_hooks: bool) -> tuple[pluggy.PluginManager, Registry]:
    pm = new_plugin_manager(load_entry_points, trace_hooks)
    return pm, build_registry(pm)


def load(load_entry_points: bool | None = None) -> tuple[pluggy.PluginManager, Registry]:
    """The plugin manager and the registry built from it (cached per process)."""
    if load_entry_points is None:
        load_entry_points = not autoload_disabled()
    return _cached(load_entry_points, hook_trace_requested())


def get_registry() -> Registry:
    return load()[1]
