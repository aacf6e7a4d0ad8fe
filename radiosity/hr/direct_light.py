"""Direct illuminance on the solver's elements, and how well each element's rule resolves it.

``Ed[i]`` [lux] is the mean direct illuminance of element ``i`` by the degree-2 rule (three
points, :data:`~radiosity.hr.formfactor.QUAD_BARY`); ``dEd[i]`` [lux] its error: twice the
difference to the embedded centroid rule beyond the caller's quadrature resolution. The
refinement splits elements where ``rho A dEd / 2`` (misplaced reflected flux [lm]) is large.
The rule's three values also fit the direct light linearly over the element
(:meth:`DirectLight.vertex_deviation`), which the final gather integrates over a sender near
the point (:func:`radiosity.hr.gather.irradiance`).
"""

from __future__ import annotations

import inspect
from typing import Callable

import numpy as np

from .elements import Elements
from .formfactor import QUAD_BARY

__all__ = ["DirectLight", "with_occluders"]


class DirectLight:
    """``Ed`` and ``dEd`` (n,) [lux] of every element of ``elements``, filled as elements appear.

    ``direct`` is the 2-argument callable ``(points (k,3) [m], unit normals (k,3)) -> lux (k,)``
    (shadowed, all luminaires; :func:`with_occluders` binds the solver's occluders);
    ``resolution`` the relative difference between its values at nearby points that its own
    quadrature cannot resolve (see :func:`radiosity.hr.solve_indirect`'s ``direct_resolution``).
    """

    def __init__(self, elements: Elements, direct: Callable[..., np.ndarray],
                 resolution: float = 0.0):
        self.elements = elements
        self.direct = direct
        self.resolution = float(resolution)
        self._Ed = np.zeros(0)
        self._dEd = np.zeros(0)
        self._Ed3 = np.zeros((0, 3))

    @property
    def Ed(self) -> np.ndarray:
        """(n,) [lux] mean direct illuminance of every element (a view, writable)."""
        return self._Ed[: self.elements.n]

    @property
    def dEd(self) -> np.ndarray:
        """(n,) [lux] the error of :attr:`Ed` (a view, writable)."""
        return self._dEd[: self.elements.n]

    def vertex_deviation(self, ids: np.ndarray) -> np.ndarray:
        """(k, 3) [lux] the direct illuminance of elements ``ids`` at their three vertices less
        their mean :attr:`Ed`: the linear function through the rule's three points (exact for
        light varying linearly over the element; its mean over the element is :attr:`Ed`)."""
        e3 = self._Ed3[np.asarray(ids, np.int64)]
        return e3 @ _VERTEX_FROM_RULE.T - e3.mean(1, keepdims=True)

    def _grow(self) -> None:
        n = self.elements.n
        if len(self._Ed) < n:
            cap = max(n, int(1.6 * len(self._Ed)))
            self._Ed = np.concatenate([self._Ed, np.zeros(cap - len(self._Ed))])
            self._dEd = np.concatenate([self._dEd, np.zeros(cap - len(self._dEd))])
            self._Ed3 = np.concatenate([self._Ed3, np.zeros((cap - len(self._Ed3), 3))])

    def evaluate(self, ids: np.ndarray) -> None:
        """Fill ``Ed`` and ``dEd`` of elements ``ids`` (the rule's 3 points and the centroid)."""
        self._grow()
        if len(ids) == 0:
            return
        elem = self.elements
        X = np.concatenate([elem.quad_points(ids), elem.centroid[ids][:, None]], 1)
        nn = np.repeat(elem.normal[ids], 4, axis=0)
        e = self._call(X.reshape(-1, 3), nn).reshape(-1, 4)
        self._Ed[ids] = e[:, :3].mean(1)
        self._Ed3[ids] = e[:, :3]
        # error of the mean: the degree-2 rule against the embedded centroid rule
        self._dEd[ids] = beyond(self._Ed[ids], e[:, 3], self.resolution)

    def probe_roots(self) -> None:
        """Widen the root patches' ``dEd`` with a 16-point probe (the centroids of their level-2
        sub-triangles): a lit spot smaller than a root patch -- light through a small opening --
        can fall between the element rule's four points, which then agree on darkness and never
        ask for a split (a 0.2 m hole's spot on 2 m ceiling patches: 1.3 % of the flux lost).
        Where the probe's mean disagrees with the rule, the patch is split."""
        from .formfactor import subdivide_triangles

        elem = self.elements
        k = elem.n_roots
        sub = subdivide_triangles(elem.verts[:k], 2).reshape(k, 16, 3, 3).mean(axis=2)
        e = self._call(sub.reshape(-1, 3), np.repeat(elem.normal[:k], 16, axis=0)).reshape(k, 16)
        self._dEd[:k] = np.maximum(self._dEd[:k],
                                   beyond(e.mean(1), self._Ed[:k], self.resolution))

    def _call(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        e = np.asarray(self.direct(points, normals), float)
        if not np.all(np.isfinite(e)) or (e < 0).any():
            raise ValueError("direct illuminance callable returned negative or non-finite lux")
        return e


#: Vertex values of the linear function through values at the rule's points:
#: ``vertex = _VERTEX_FROM_RULE @ rule`` (the rule's points are ``QUAD_BARY @ vertices``).
_VERTEX_FROM_RULE = np.linalg.inv(QUAD_BARY)


def beyond(a: np.ndarray, b: np.ndarray, resolution: float) -> np.ndarray:
    """Twice the difference of two estimates beyond ``resolution`` of the larger."""
    return 2.0 * np.maximum(0.0, np.abs(a - b) - resolution * np.maximum(a, b))


def with_occluders(direct, occluders):
    """``direct`` as a 2-argument callable, shadowed by ``occluders`` if it takes them."""
    try:
        takes = "occluders" in inspect.signature(direct).parameters
    except (TypeError, ValueError):
        takes = False
    if not takes:
        return direct
    return lambda points, normals: direct(points, normals, occluders=occluders)
