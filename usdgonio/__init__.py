"""usdgonio: radiosity global illumination for OpenUSD stages with measured luminaires."""

__version__ = "0.1.0"
