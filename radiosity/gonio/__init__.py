"""Goniometric intensity distributions: tables and their reconstructions on the sphere.

``build_model(name, table, **params)`` returns an :class:`IntensityModel` (light-frame unit
directions in, candela out); :data:`MODEL_NAMES` lists the names, :data:`DEFAULT_MODEL` is the
project's best model.
"""

from __future__ import annotations

from .bilinear import BilinearModel
from .kernels import KernelModel, KernelPaperModel
from .mls import LocalPolynomialModel
from .model import IntensityModel, integrate_sphere
from .table import AngularTable
from .tabulated import TabulatedModel

__all__ = ["AngularTable", "IntensityModel", "BilinearModel", "KernelPaperModel", "KernelModel",
           "LocalPolynomialModel", "TabulatedModel", "build_model", "MODEL_NAMES",
           "DEFAULT_MODEL", "FAST_MODEL", "integrate_sphere"]

_REGISTRY = {cls.name: cls for cls in (LocalPolynomialModel, TabulatedModel, BilinearModel,
                                       KernelPaperModel, KernelModel)}

MODEL_NAMES: tuple[str, ...] = tuple(_REGISTRY)
#: The most accurate model (``bench/photometry``): what ``usdgonio photometry sample`` uses.
DEFAULT_MODEL = LocalPolynomialModel.name
#: What the solver evaluates in its inner loop: the default model, tabulated.
FAST_MODEL = TabulatedModel.name


def build_model(name: str, table: AngularTable, **params) -> IntensityModel:
    """The reconstruction ``name`` of ``table``; ``params`` are the model's own options."""
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(_REGISTRY)}") from None
    return cls(table, **params)
