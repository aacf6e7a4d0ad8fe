"""Goniometric intensity distributions: tables and their reconstructions on the sphere.

``build_model(name, table, **params)`` returns an :class:`IntensityModel` (light-frame unit
directions in, candela out); :data:`MODEL_NAMES` lists the names, :data:`DEFAULT_MODEL` is the
project's best model.
"""

from __future__ import annotations

from .bilinear import BilinearModel
from .model import IntensityModel, integrate_sphere
from .table import AngularTable

__all__ = ["AngularTable", "IntensityModel", "BilinearModel", "build_model", "MODEL_NAMES",
           "DEFAULT_MODEL", "integrate_sphere"]

_REGISTRY = {
    BilinearModel.name: BilinearModel,
}

MODEL_NAMES: tuple[str, ...] = tuple(_REGISTRY)
DEFAULT_MODEL = "bilinear"


def build_model(name: str, table: AngularTable, **params) -> IntensityModel:
    """The reconstruction ``name`` of ``table``; ``params`` are the model's own options."""
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(_REGISTRY)}") from None
    return cls(table, **params)
