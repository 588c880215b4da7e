"""Plugin manager: discover plugins, collect their force terms and field models."""

from __future__ import annotations

from importlib.metadata import entry_points

import pluggy

from gossamer.core import hookspecs
from gossamer.core.errors import PluginError

GROUP = "gossamer"


class Registry:
    """What the plugins registered: force-term and field-model classes by name."""

    def __init__(self):
        self.forces: dict[str, type] = {}
        self.fields: dict[str, type] = {}
        self.origin: dict[str, str] = {}
        self._current = "<manual>"

    def _add(self, table, kind, cls):
        name = getattr(cls, "name", "")
        if not name:
            raise PluginError(f"plugin {self._current}: {kind} class {cls.__qualname__} has no 'name'")
        if name in table and table[name] is not cls:
            raise PluginError(f"plugin {self._current}: {kind} '{name}' is already registered by "
                              f"{self.origin[kind + ':' + name]}; choose another name")
        table[name] = cls
        self.origin[kind + ":" + name] = self._current

    def add_force(self, cls):
        self._add(self.forces, "force", cls)

    def add_field(self, cls):
        self._add(self.fields, "field", cls)


def plugin_manager(load_entry_points: bool = True, extra_plugins=()) -> pluggy.PluginManager:
    """A plugin manager with every installed plugin (entry points) and ``extra_plugins``."""
    manager = pluggy.PluginManager(GROUP)
    manager.add_hookspecs(hookspecs)
    if load_entry_points:
        for point in sorted(entry_points(group=GROUP), key=lambda p: p.name):
            try:
                module = point.load()
            except Exception as error:  # a broken third-party plugin must name itself
                raise PluginError(f"plugin '{point.name}' ({point.value}) failed to import: "
                                  f"{type(error).__name__}: {error}. Fix: reinstall or uninstall "
                                  f"the package that provides it") from error
            if manager.get_plugin(point.name) is None:
                manager.register(module, name=point.name)
    for plugin in extra_plugins:
        manager.register(plugin)
    return manager


def build_registry(manager: pluggy.PluginManager | None = None) -> Registry:
    """Ask every plugin to register its classes."""
    manager = manager or plugin_manager()
    registry = Registry()
    for impl in manager.hook.gossamer_register_forces.get_hookimpls():
        registry._current = impl.plugin_name
        impl.function(registry=registry)
    for impl in manager.hook.gossamer_register_fields.get_hookimpls():
        registry._current = impl.plugin_name
        impl.function(registry=registry)
    registry._current = "<manual>"
    return registry
