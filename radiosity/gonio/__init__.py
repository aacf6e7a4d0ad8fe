"""Goniometric intensity distributions: tables and their reconstructions on the sphere.

``build_model(name, table, **params)`` returns an :class:`IntensityModel` (light-frame unit
directions in, candela out); :data:`MODEL_NAMES` lists the names, :data:`DEFAULT_MODEL` is the
project's best model.

The models' modules (scipy among them) are imported on first use, so that reading the names
(the command line's ``--model`` choices) costs nothing.
"""

from __future__ import annotations

import importlib

from ..lazy import lazy_attributes

__all__ = ["AngularTable", "IntensityModel", "BilinearModel", "KernelPaperModel", "KernelModel",
           "LocalPolynomialModel", "TabulatedModel", "build_model", "model_class", "MODEL_NAMES",
           "DEFAULT_MODEL", "FAST_MODEL", "integrate_sphere"]

#: Model name -> (module, class); each class's ``name`` equals its key (tested).
_REGISTRY = {
    "kernel": ("mls", "LocalPolynomialModel"),
    "tabulated": ("tabulated", "TabulatedModel"),
    "bilinear": ("bilinear", "BilinearModel"),
    "kernel-paper": ("kernels", "KernelPaperModel"),
    "kernel-fit": ("kernels", "KernelModel"),
}
#: Where the public names live (imported lazily).
_WHERE = {cls: module for module, cls in _REGISTRY.values()} | {
    "IntensityModel": "model", "integrate_sphere": "model", "AngularTable": "table"}

MODEL_NAMES: tuple[str, ...] = tuple(_REGISTRY)
#: The most accurate model (``bench/photometry``): what ``usdgonio photometry sample`` uses.
DEFAULT_MODEL = "kernel"
#: What the solver evaluates in its inner loop: the default model, tabulated.
FAST_MODEL = "tabulated"


def model_class(name: str) -> type:
    """The :class:`IntensityModel` subclass of model ``name``; :class:`ValueError` if unknown."""
    try:
        module, cls = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(_REGISTRY)}") from None
    return getattr(importlib.import_module(f".{module}", __name__), cls)


def build_model(name: str, table, **params):
    """The reconstruction ``name`` of ``table`` (an :class:`AngularTable`); ``params`` are the
    model's own options."""
    return model_class(name)(table, **params)


__getattr__, __dir__ = lazy_attributes(__name__, _WHERE, __all__, globals())
