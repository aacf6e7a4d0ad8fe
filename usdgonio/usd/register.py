"""Registration of the codeless usdGonio schema plugin (``usdgonio/usd/resources``).

OpenUSD reads a schema plugin only if it is registered before the schema registry is first built
(opening a stage with typed prims builds it); a late registration declares the types but the
schemas never appear in that process (research/usd.md §1.4). ``import usdgonio`` therefore calls
:func:`ensure_plugin` first thing: if OpenUSD's ``pxr.Usd`` is already loaded it registers the
plugin now; otherwise it registers it the moment ``pxr.Usd`` is first imported (an import hook
that removes itself), before anything can use the schema registry, so that importing usdgonio
costs nothing a command such as ``usdgonio --help`` would not use (loading OpenUSD is ~0.3 s of
CPU). Outside Python (usdview, Houdini, Maya...), point ``PXR_PLUGINPATH_NAME`` at
:func:`plugin_dir`.

:func:`register_plugin` imports ``pxr.Plug``; :func:`schemas_available` imports ``pxr.Usd``.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys
from pathlib import Path

__all__ = ["PLUGIN_NAME", "plugin_dir", "ensure_plugin", "register_plugin", "schemas_available"]

#: Name of the plugin in plugInfo.json.
PLUGIN_NAME = "usdGonio"
#: The OpenUSD module whose first import registers the plugin (the schema registry's own).
_TRIGGER = "pxr.Usd"


def plugin_dir() -> Path:
    """Directory holding ``plugInfo.json`` and ``generatedSchema.usda`` (ships in the wheel)."""
    return Path(__file__).resolve().parent / "resources"


class _RegisterOnImport(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Import hook: the first import of :data:`_TRIGGER` runs as usual, then registers the
    plugin; the hook leaves ``sys.meta_path`` on that first import."""

    def find_spec(self, fullname, path, target=None):
        if fullname != _TRIGGER:
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(fullname, path, target)
        if spec is None or spec.loader is None:
            return spec
        self._loader = spec.loader
        spec.loader = self
        return spec

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module) -> None:
        self._loader.exec_module(module)
        register_plugin()


def ensure_plugin() -> None:
    """Register the plugin now if ``pxr.Usd`` is loaded, else on its first import."""
    if _TRIGGER in sys.modules:
        register_plugin()
    elif not any(isinstance(f, _RegisterOnImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterOnImport())


def register_plugin() -> bool:
    """Register the plugin with OpenUSD's plugin registry; True if it is registered.

    Idempotent and cheap. Registering after the schema registry was built has no effect on
    schemas (OpenUSD limitation); :func:`schemas_available` tells whether they are live.
    """
    from pxr import Plug

    registry = Plug.Registry()
    if registry.GetPluginWithName(PLUGIN_NAME) is None:
        registry.RegisterPlugins(str(plugin_dir()))
    return registry.GetPluginWithName(PLUGIN_NAME) is not None


def schemas_available() -> bool:
    """True if the schema registry knows ``GonioLightAPI`` in this process."""
    from pxr import Usd

    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("GonioLightAPI") is not None
