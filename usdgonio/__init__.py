"""usdgonio: radiosity global illumination for OpenUSD stages with measured luminaires.

Importing the package makes the codeless usdGonio schema plugin (``GonioLightAPI``,
``GonioLightmapAPI``, ``GonioBakeSettings``, ``GonioSensorGrid``) known to OpenUSD before anything
else can build the schema registry (:func:`usdgonio.usd.register.ensure_plugin`): import
``usdgonio`` before opening stages. It does not load OpenUSD itself.
"""

from .usd.register import ensure_plugin as _ensure_plugin

_ensure_plugin()

__version__ = "0.1.0"
