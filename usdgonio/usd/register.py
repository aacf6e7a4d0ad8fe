"""Registration of the codeless usdGonio schema plugin (``usdgonio/usd/resources``).

OpenUSD reads a schema plugin only if it is registered before the schema registry is first built
(opening a stage with typed prims builds it); a late registration declares the types but the
schemas never appear in that process (research/usd.md §1.4). ``import usdgonio`` therefore calls
:func:`ensure_plugin` first thing: before OpenUSD is loaded it only adds :func:`plugin_dir` to
``PXR_PLUGINPATH_NAME``, which OpenUSD reads when it loads (``import pxr.Tf``, ~0.3 s of CPU a
command such as ``usdgonio --help`` never pays); once loaded it registers the plugin directly.
Outside Python (usdview, Houdini, Maya...), point ``PXR_PLUGINPATH_NAME`` at :func:`plugin_dir`.

:func:`register_plugin` imports ``pxr.Plug``; :func:`schemas_available` imports ``pxr.Usd``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["PLUGIN_NAME", "PLUGIN_PATH_VAR", "plugin_dir", "ensure_plugin", "register_plugin",
           "schemas_available"]

#: Name of the plugin in plugInfo.json.
PLUGIN_NAME = "usdGonio"
#: The environment variable OpenUSD reads its extra plugin folders from when it loads.
PLUGIN_PATH_VAR = "PXR_PLUGINPATH_NAME"


def plugin_dir() -> Path:
    """Directory holding ``plugInfo.json`` and ``generatedSchema.usda`` (ships in the wheel)."""
    return Path(__file__).resolve().parent / "resources"


def ensure_plugin() -> None:
    """Make the plugin known to OpenUSD at no cost before OpenUSD is loaded: add
    :func:`plugin_dir` to :data:`PLUGIN_PATH_VAR` (read when ``pxr.Tf`` loads; child processes
    inherit it); if any ``pxr`` module is already loaded, :func:`register_plugin` instead."""
    if any(name == "pxr" or name.startswith("pxr.") for name in sys.modules):
        register_plugin()
        return
    here = str(plugin_dir())
    paths = [p for p in os.environ.get(PLUGIN_PATH_VAR, "").split(os.pathsep) if p]
    if here not in paths:
        os.environ[PLUGIN_PATH_VAR] = os.pathsep.join([here] + paths)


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
