"""The OpenUSD side of usdgonio: the codeless schema plugin, authoring and reading lights.

Submodules: :mod:`~usdgonio.usd.register` (plugin registration, imported by ``usdgonio``),
:mod:`~usdgonio.usd.schema` (names and defaults), :mod:`~usdgonio.usd.stage` (opening stages,
writing edits atomically), :mod:`~usdgonio.usd.lights_author`, :mod:`~usdgonio.usd.lights_import`,
:mod:`~usdgonio.usd.lights_read`, :mod:`~usdgonio.usd.usdlux` (plain UsdLux photometry).
Names are imported lazily so that ``import usdgonio`` stays cheap.
"""

from __future__ import annotations

from radiosity.lazy import lazy_attributes

__all__ = ["read_lights", "LightWarning", "add_light", "apply_gonio_light", "import_ies_lights",
           "open_stage", "EditSession", "StageError", "LightError", "register_plugin",
           "plugin_dir", "schemas_available"]

_WHERE = {
    "read_lights": "lights_read", "LightWarning": "lights_read",
    "add_light": "lights_author", "apply_gonio_light": "lights_author",
    "import_ies_lights": "lights_import",
    "open_stage": "stage", "EditSession": "stage", "StageError": "stage", "LightError": "stage",
    "register_plugin": "register", "plugin_dir": "register", "schemas_available": "register",
}


__getattr__, __dir__ = lazy_attributes(__name__, _WHERE, __all__, globals())
