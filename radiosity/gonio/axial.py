"""Local quadratic smoothing of a rotationally symmetric (one-plane) table along its one axis.

A rotational file holds one polar line I(gamma). Replicating it around the circle and fitting a
2-D surface (as :mod:`radiosity.gonio.mls` does for other tables) spends the smoothing on an
axis with no information: a support of s grid steps averages ~2s measurements, not ~s^2, and
around the pole the replicated ring is a disc of identical copies. This module fits the line
itself: at a query angle gamma, a quadratic in (gamma_j - gamma) weighted by the paper's kernel
profile ``w = (1 - (d / h_j)^2)^k`` with ``h_j = support * (local spacing at node j)``.

* The line continues through each pole it reaches into the opposite half-plane (gamma -> -gamma,
  gamma -> 360 - gamma), the same values mirrored: the reconstruction is even about the pole,
  hence C1 there on the sphere, and the pole is an interior point of the fit.
* Where dark samples (below :data:`DARK` of the peak) carry part of the weight (a beam edge, the
  horizon of a downlight) the value blends continuously into linear interpolation, which is
  exact at a hinge; fully linear once a third of the weight is dark (as in 2-D).
* The support is chosen per table from its own data. A clean line (noise below
  ``clean_below``) is interpolated (:data:`CLEAN_SUPPORT`); on a noisy one the support of
  :data:`AXIAL_SUPPORTS` with the least mean of two risk estimates, each over the lit
  measurements weighted by the solid angle they stand for (the error that matters is over the
  sphere, where a node near the pole counts for little): Stein's unbiased risk estimate at the
  nodes, and the error predicting every other node from the rest (both halves, the held
  values' noise variance subtracted) - the line between its nodes. Stein's estimate alone was
  measured to pick wider supports than the best on the bench's noisy batwing and Lambertian
  lines (a quadratic's variance at a node is not its variance between nodes); the hold-out
  alone, which sees the bias at twice the grid step, narrower ones.

Angles in radians inside, candela out.
"""

from __future__ import annotations

import numpy as np

__all__ = ["AxialSmoother", "AXIAL_SUPPORTS", "CLEAN_SUPPORT"]

#: Supports (half-width in grid steps) the risk estimate chooses from, narrowest first.
AXIAL_SUPPORTS: tuple[float, ...] = (1.5, 1.75, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0, 10.0,
                                     12.0, 16.0)
#: Support of a clean line: the narrowest whose quadratic every query determines (>= 4 nodes),
#: i.e. interpolation. Leave-one-out, which scores a prediction across a two-step gap, was
#: measured to pick 2.5-16 steps on the bench's clean lines and lose to this by 2.6-18x.
CLEAN_SUPPORT = 2.0
DARK = 1e-3
_BLEND_GAIN = 3.0
_RIDGE = np.array([0.0, 1e-4, 1e-2])  # on the constant, linear, quadratic coefficients
_BLOCK = 2048  # queries per dense block


class AxialSmoother:
    """I(gamma) [cd] from one polar line ``values`` at ``polar`` [rad] (strictly increasing).

    ``noise`` is the relative measurement noise (``< clean_below``: clean); ``support`` [grid
    steps] fixes the support instead of choosing it.
    """

    def __init__(self, polar: np.ndarray, values: np.ndarray, noise: float,
                 support: float | None = None, degree: int = 3, clean_below: float = 0.005):
        x = np.asarray(polar, dtype=float)
        y = np.asarray(values, dtype=float)
        self.polar, self.values, self.noise, self.degree = x, y, float(noise), int(degree)
        src = np.arange(x.size)
        if np.isclose(x[0], 0.0):   # continue through gamma = 0
            x, y, src = np.r_[-x[:0:-1], x], np.r_[y[:0:-1], y], np.r_[src[:0:-1], src]
        if np.isclose(self.polar[-1], np.pi):   # and through gamma = 180
            k = self.polar.size - 1
            x = np.r_[x, 2 * np.pi - self.polar[-2::-1]]
            y = np.r_[y, self.values[-2::-1]]
            src = np.r_[src, np.arange(k - 1, -1, -1)]
        gaps = np.diff(x)
        self._x, self._y, self._src = x, y, src
        self._step = np.maximum(np.r_[gaps[:1], gaps], np.r_[gaps, gaps[-1:]])
        self._dark = (y <= DARK * self.values.max()).astype(float)
        self.clean = self.noise < clean_below
        # solid angle each measurement stands for: the zone between its mid-angles
        mid = np.r_[self.polar[0], 0.5 * (self.polar[1:] + self.polar[:-1]), self.polar[-1]]
        # dark nodes are not scored: there every candidate is the linear interpolant, and
        # leaving out a node at a hinge (the horizon of a downlight) tests nothing but the hinge
        self._area = (np.cos(mid[:-1]) - np.cos(mid[1:])) * (self.values > DARK * y.max())
        self.scores = {}
        if support is None and self.clean:
            support = CLEAN_SUPPORT
        elif support is None:
            self.scores = {s: 0.5 * (self._risk(s) + self._holdout_risk(s))
                           for s in AXIAL_SUPPORTS}
            support = min(self.scores, key=self.scores.get)
        self.support = float(support)

    # ------------------------------------------------------------------------------ fitting
    def _fit(self, q: np.ndarray, support: float, self_of: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(fitted value, dark weight share, self-influence of node ``self_of``) at angles q."""
        d = self._x[None, :] - q[:, None]
        w = np.clip(1.0 - (d / (support * self._step)) ** 2, 0.0, None) ** self.degree
        wsum = w.sum(1)
        sw = np.where(wsum > 0, wsum, 1.0)
        dark = (w @ self._dark) / sw
        scale = np.sqrt((w * d * d).sum(1) / sw)
        t = d / np.where(scale > 0, scale, 1.0)[:, None]
        wt = w * t
        wt2 = wt * t
        m = [wsum, wt.sum(1), wt2.sum(1), (wt2 * t).sum(1), (wt2 * t * t).sum(1)]
        gram = np.stack([np.stack(m[i:i + 3], 1) for i in range(3)], 1)     # (n, 3, 3) Hankel
        gram += sw[:, None, None] * np.diag(_RIDGE)[None]
        gram[wsum == 0] = np.eye(3)
        # the value is row 0 of G^-1 applied to the moments of the data (G is symmetric)
        row0 = np.linalg.solve(gram, np.broadcast_to(np.eye(3)[:, :1], (q.size, 3, 1)))[:, :, 0]
        rhs = np.stack([w @ self._y, wt @ self._y, wt2 @ self._y], 1)
        value = np.einsum("ni,ni->n", row0, rhs)
        influence = np.zeros(q.size)
        if self_of is not None:
            own = self._src[None, :] == self_of[:, None]
            shape = w * (row0[:, :1] + row0[:, 1:2] * t + row0[:, 2:] * t * t)  # d value/d y_j
            influence = np.where(own, shape, 0.0).sum(1)
        return value, dark, influence

    def _risk(self, support: float) -> float:
        """Stein's unbiased estimate of the solid-angle-weighted mean squared error [cd^2] at
        the measurements, ``r^2 + 2 s^2 H - s^2`` with ``s = noise x value``, of the model as
        evaluated (the fit blended into linear interpolation, which at a node is the node's
        value: influence 1, its noise kept). Generalised cross-validation, which needs no noise
        level, was measured to pick interpolation (r = 0 and H = 1 at 3-node supports).
        """
        nodes = np.arange(self.polar.size)
        fit, dark, h_fit = self._fit(self.polar, support, self_of=nodes)
        b = np.clip(_BLEND_GAIN * dark, 0.0, 1.0)
        a = self._area / self._area.sum()
        r = (1 - b) * (fit - self.values)
        h = (1 - b) * h_fit + b
        var = (self.noise * self.values) ** 2
        return float(np.sum(a * (r ** 2 + 2 * var * h - var)))

    def _holdout_risk(self, support: float) -> float:
        """Solid-angle-weighted mean squared error [cd^2] predicting every other measurement
        from the others (both halves; the line's ends always kept) with ``support`` steps of
        the reduced line, minus the held values' noise variance."""
        n = self.polar.size
        if n < 7:
            return self._risk(support)
        total = 0.0
        for parity in (0, 1):
            keep = np.arange(n) % 2 == parity
            keep[[0, -1]] = True
            held = ~keep
            line = AxialSmoother(self.polar[keep], self.values[keep], self.noise, support,
                                 self.degree)
            err = line(self.polar[held]) - self.values[held]
            total += np.sum(self._area[held] * (err ** 2 - (self.noise * self.values[held]) ** 2))
        return float(total / np.sum(self._area))

    # ---------------------------------------------------------------------------- evaluation
    def __call__(self, polar: np.ndarray) -> np.ndarray:
        """Intensity [cd] at polar angles [rad] (within the line's range), >= 0."""
        g = np.asarray(polar, dtype=float).ravel()
        out = np.empty(g.size)
        for start in range(0, g.size, _BLOCK):
            q = g[start:start + _BLOCK]
            fit, dark, _ = self._fit(q, self.support)
            b = np.clip(_BLEND_GAIN * dark, 0.0, 1.0)
            linear = np.interp(q, self.polar, self.values)
            out[start:start + _BLOCK] = (1 - b) * np.maximum(fit, 0.0) + b * linear
        return out.reshape(np.shape(polar))
