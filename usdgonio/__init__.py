"""usdgonio: radiosity global illumination for OpenUSD stages with measured luminaires.

Importing the package registers the codeless usdGonio schema plugin (``GonioLightAPI``,
``GonioLightmapAPI``, ``GonioBakeSettings``, ``GonioSensorGrid``) with OpenUSD before anything
else can build the schema registry: import ``usdgonio`` before opening stages.
"""

from .usd.register import register_plugin as _register_plugin

_register_plugin()

__version__ = "0.1.0"
