"""Registration of the codeless usdGonio schema plugin (``usdgonio/usd/resources``).

OpenUSD reads a schema plugin only if it is registered before the schema registry is first built
(opening a stage with typed prims builds it); a late registration declares the types but the
schemas never appear in that process (research/usd.md §1.4). ``import usdgonio`` therefore calls
:func:`register_plugin` first thing. Outside Python (usdview, Houdini, Maya...), point
``PXR_PLUGINPATH_NAME`` at :func:`plugin_dir`.

This module imports only ``pxr.Plug`` (cheap); :func:`schemas_available` imports ``pxr.Usd``.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["PLUGIN_NAME", "plugin_dir", "register_plugin", "schemas_available"]

#: Name of the plugin in plugInfo.json.
PLUGIN_NAME = "usdGonio"


def plugin_dir() -> Path:
    """Directory holding ``plugInfo.json`` and ``generatedSchema.usda`` (ships in the wheel)."""
    return Path(__file__).resolve().parent / "resources"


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
