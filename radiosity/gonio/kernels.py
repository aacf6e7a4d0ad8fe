"""Kernel reconstructions of a goniometric distribution (Albin & Peroche 2003).

Two models share the igloo index of :mod:`radiosity.gonio.igloo`:

``kernel-paper``
    The published method, exactly: one zonal kernel per measurement (every grid node, the
    repeated poles included), ``F(X) = dw * sum_i F_i K(X . X_i)`` with
    ``K(t) = (k+1) / (2 pi (1-rho)) * ((t-rho)/(1-rho))^k`` on ``[rho, 1]``,
    ``rho = cos(0.6 ds)`` (the paper prints ``cos^-1``, a typo: its own example ds = 30 deg gives
    rho = 0.951 = cos 18 deg), and one constant ``dw`` fitted by least squares,
    ``dw = sum G(X_i) F_i / sum G(X_i)^2`` with ``G`` the unscaled sum. It approximates: it
    blurs, and where kernels are narrower than the sample spacing it leaves holes.

``kernel-fit``
    The paper's kernel made to fit real grids by fitted weights (the project's default, ``kernel``,
    is the local-polynomial form of :mod:`radiosity.gonio.mls`):

    * one kernel per *distinct* direction (poles merged);
    * elliptical support from the local spacing: ``q = (u/h_plane)^2 + (v/h_polar)^2`` with
      (u, v) the tangent-plane coordinates of X around the centre along the grid lines and
      ``h = support * spacing``; ``(1 - q)^k`` is the paper's profile ``((t-rho)/(1-rho))^k``
      with an anisotropic distance, so coarse-azimuth / fine-polar grids are covered without
      blurring the fine direction;
    * normalised (partition of unity): ``F = sum b_j B_j / sum B_j``, no holes, constants exact;
    * coefficients ``b >= 0`` fitted to the measurements by regularised sparse least squares
      (``||A b - F||^2 + lam^2 ||b - F||^2``), with ``lam`` set by the discrepancy principle
      from the measurement noise estimated in the data: it interpolates clean data and smooths
      noisy data; ``b >= 0`` keeps the intensity non-negative everywhere;
    * flux preserved: a heavily weighted row ``sum_j b_j m_j = Phi`` with ``m_j`` the exact
      integral of the normalised basis function, ``Phi`` the table's flux;
    * zero outside the measured range (a step, not smeared across the edge of a 0..90 file).

    With degree k >= 2 the reconstruction is C1 inside the measured range.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .igloo import IglooIndex
from .model import IntensityModel
from .samples import SampleSet, table_samples
from .table import AngularTable, canonical_directions

__all__ = ["KernelPaperModel", "KernelModel", "paper_support", "estimate_noise"]

_PAIR_BUDGET = 1 << 21  # kernel evaluations held in memory at once


def paper_support(ds_rad: float) -> float:
    """The paper's support parameter rho = cos(0.6 ds) for a grid step ds [rad]."""
    return float(np.cos(0.6 * ds_rad))


def zonal_kernel(t: np.ndarray, rho: float, degree: int) -> np.ndarray:
    """Paper eq. 4: K(t) = (k+1)/(2 pi (1-rho)) ((t-rho)/(1-rho))^k on [rho, 1], else 0.

    It integrates to 1 over the sphere.
    """
    s = np.clip((t - rho) / (1.0 - rho), 0.0, None)
    return (degree + 1) / (2 * np.pi * (1.0 - rho)) * s ** degree


class _PairwiseModel(IntensityModel):
    """Shared machinery: evaluate kernel sums over the (query, kernel) pairs of an igloo."""

    chunk = 1 << 13
    index: IglooIndex

    def _pair_blocks(self, directions: np.ndarray):
        """Yield (query slice, query idx, kernel idx) with a bounded number of pairs."""
        n = directions.shape[0]
        step = self.chunk
        start = 0
        while start < n:
            block = directions[start:start + step]
            q, k = self.index.pairs(block)
            if q.size > _PAIR_BUDGET and step > 64:
                step //= 2
                continue
            yield slice(start, start + block.shape[0]), q, k
            start += block.shape[0]


class KernelPaperModel(_PairwiseModel):
    """The published method (see module doc): zonal kernels on every measured node."""

    name = "kernel-paper"

    def __init__(self, table: AngularTable, degree: int = 2, support_factor: float = 0.6):
        super().__init__(table)
        if degree < 1:
            raise ValueError("kernel degree must be >= 1")
        self.degree = int(degree)
        steps = [np.median(np.diff(table.polar_deg))]
        planes = table.plane_deg[:-1] if table.periodic else table.plane_deg
        if planes.size > 1:
            steps.append(np.median(np.diff(table.plane_deg)))
        self.ds = float(np.radians(max(steps)))
        if planes.size == 1:
            # rotationally symmetric: expand to the full sphere at the grid step
            n = max(4, int(round(2 * np.pi / self.ds)))
            planes = planes[0] + np.arange(n) * (360.0 / n)
            values = np.repeat(table.candela[:1], n, axis=0)
        else:
            values = table.candela[:planes.size]
        d = canonical_directions(table.polar_deg[None, :], planes[:, None]) @ table.rotation.T
        self.centres = d.reshape(-1, 3)
        self.values = values.reshape(-1)
        self.rho = float(np.cos(support_factor * self.ds))
        radius = support_factor * self.ds
        self.index = IglooIndex(self.centres, np.full(self.values.size, radius), table.rotation)
        g = self._unscaled(self.centres)
        denom = float(np.dot(g, g))
        self.dw = float(np.dot(g, self.values) / denom) if denom > 0 else 0.0

    def _unscaled(self, directions: np.ndarray) -> np.ndarray:
        out = np.zeros(directions.shape[0])
        for sl, q, k in self._pair_blocks(directions):
            t = np.einsum("ij,ij->i", directions[sl][q], self.centres[k])
            out[sl] = np.bincount(q, weights=self.values[k] * zonal_kernel(t, self.rho,
                                  self.degree), minlength=sl.stop - sl.start)
        return out

    def _evaluate(self, directions: np.ndarray) -> np.ndarray:
        return self.dw * self._unscaled(directions)

    def flux(self) -> float:
        """Each kernel integrates to 1, so the flux is dw * sum F_i (closed form)."""
        return float(self.dw * self.values.sum())


def estimate_noise(table: AngularTable, floor: float = 0.05, mirror_pole: bool = False) -> float:
    """Relative (multiplicative) measurement noise of a table, estimated from its data.

    Each interior node along a polar line is predicted by the polynomial through its ``h``
    neighbours on either side (h = 2, 3, 4: cubic, quintic, septic). A smooth distribution
    leaves an O(step^(2h)) residual, noise leaves its own; the residual relative to the node
    value, divided by the noise gain of the predictor, is a noise sample, and each order's
    estimate is their median absolute value / 0.6745 (robust to beam edges), over nodes brighter
    than ``floor`` times the peak. The estimate is the smallest over the orders: noise is seen by
    every order, the model error of a peaked distribution only by the low ones.

    ``mirror_pole``: for a one-plane (rotationally symmetric) table starting at gamma = 0, continue
    the polar line through the pole (see below), so that a narrow spot has enough nodes.
    """
    x = table.polar_deg
    cd = table.candela[:-1] if table.periodic else table.candela
    if mirror_pole and cd.shape[0] == 1 and np.isclose(x[0], 0.0):
        # one plane (rotationally symmetric): its polar line continues through the pole into
        # the opposite plane, the same values mirrored - interior nodes for the beam's centre,
        # which is all a narrow spot has above the floor
        x = np.concatenate([-x[:0:-1], x])
        cd = np.concatenate([cd[:, :0:-1], cd], axis=1)
    peak = cd.max()
    estimates = []
    for half in (2, 3, 4):
        if x.size < 2 * half + 1:
            break
        samples = []
        for i in range(half, x.size - half):
            idx = [i + o for o in range(-half, half + 1) if o]
            xs = x[idx]
            coef = np.array([np.prod([(x[i] - xs[m]) / (xs[l] - xs[m])
                                      for m in range(len(idx)) if m != l])
                             for l in range(len(idx))])
            pred = cd[:, idx] @ coef
            gain = np.sqrt(1.0 + np.sum(coef ** 2))
            v = cd[:, i]
            ok = v > floor * peak
            samples.append((v[ok] - pred[ok]) / (v[ok] * gain))
        s = np.concatenate(samples) if samples else np.zeros(0)
        if s.size >= 8:
            estimates.append(float(np.median(np.abs(s)) / 0.6745))
    return min(estimates) if estimates else 0.0


class KernelModel(_PairwiseModel):
    """The project's kernel reconstruction (see module doc).

    Parameters
    ----------
    table : the measurement.
    degree : k of the profile (1 - q)^k; k >= 2 gives a C1 distribution.
    support : support half-width in units of the local grid spacing (>= 1 covers every point
        between nodes).
    noise : relative measurement noise, or ``"auto"`` to estimate it (:func:`estimate_noise`).
        Noise below ``clean_below`` is treated as none (the estimator's own floor on clean data).
    """

    name = "kernel-fit"

    def __init__(self, table: AngularTable, degree: int = 3, support: float = 1.5,
                 noise: float | str = "auto", clean_below: float = 0.004,
                 rotational_plane_step_deg: float = 10.0, normalised: bool = True):
        super().__init__(table)
        self.normalised = normalised
        if degree < 2:
            raise ValueError("kernel degree must be >= 2 for a C1 distribution")
        if support < 1.0:
            raise ValueError("support must be >= 1 grid step, else the reconstruction has holes")
        self.degree = int(degree)
        self.samples: SampleSet = table_samples(table, rotational_plane_step_deg)
        s = self.samples
        h_polar = np.clip(support * s.polar_step, 1e-6, 0.9)
        h_plane = np.clip(support * s.plane_step, 1e-6, 0.9)
        self.centres = s.directions
        # rows: the centre, then the two tangent axes scaled by 1/h, for (u/h1, v/h2)
        self._axes = np.stack([s.plane_axis_tangent / h_plane[:, None],
                               s.polar_axis_tangent / h_polar[:, None]], axis=1)
        radius = np.arcsin(np.maximum(h_polar, h_plane))
        self.index = IglooIndex(self.centres, radius, table.rotation)
        self.noise = estimate_noise(table) if noise == "auto" else float(noise)
        self.target_flux = table.flux()
        self.coefficients, self.regularisation = self._fit(clean_below)

    # --------------------------------------------------------------------------- evaluation
    def _basis_pairs(self, directions: np.ndarray):
        """Yield (slice, query idx, kernel idx, B value) for blocks of directions."""
        for sl, q, k in self._pair_blocks(directions):
            x = directions[sl][q]
            t = np.einsum("ij,ij->i", x, self.centres[k])
            uv = np.einsum("ij,ikj->ik", x, self._axes[k])
            w = np.clip(1.0 - uv[:, 0] ** 2 - uv[:, 1] ** 2, 0.0, None) ** self.degree
            w[t <= 0] = 0.0
            yield sl, q, k, w

    def basis_matrix(self, directions: np.ndarray) -> sp.csr_matrix:
        """Sparse matrix of the normalised basis B_j / sum B at the directions (domain-masked)."""
        rows, cols, vals = [], [], []
        inside = self.table.in_domain(directions)
        for sl, q, k, w in self._basis_pairs(directions):
            total = np.bincount(q, weights=w, minlength=sl.stop - sl.start)
            keep = (w > 0) & inside[sl][q]
            norm = np.where(total > 0, total, 1.0) if self.normalised else np.ones_like(total)
            rows.append(q[keep] + sl.start)
            cols.append(k[keep])
            vals.append(w[keep] / norm[q[keep]])
        shape = (directions.shape[0], self.centres.shape[0])
        if not rows:
            return sp.csr_matrix(shape)
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=shape)

    def _evaluate(self, directions: np.ndarray) -> np.ndarray:
        out = np.zeros(directions.shape[0])
        b = self.coefficients
        for sl, q, k, w in self._basis_pairs(directions):
            n = sl.stop - sl.start
            total = np.bincount(q, weights=w, minlength=n)
            num = np.bincount(q, weights=w * b[k], minlength=n)
            out[sl] = np.where(total > 0, num / np.where(total > 0, total, 1.0), 0.0) \
                if self.normalised else num
        out[~self.table.in_domain(directions)] = 0.0
        return out

    # --------------------------------------------------------------------------- fitting
    def _basis_integrals(self) -> np.ndarray:
        """m_j = integral over the sphere of the normalised, domain-masked basis function j."""
        t = self.table
        polar_step = max(0.02, np.min(np.diff(t.polar_deg)) / 3)
        planes = t.plane_deg
        plane_step = 2.0 if planes.size < 3 else max(0.1, np.min(np.diff(planes)) / 3)
        n_p = int(np.ceil((t.polar_deg[-1] - t.polar_deg[0]) / polar_step))
        edges = np.linspace(t.polar_deg[0], t.polar_deg[-1], n_p + 1)
        mid = 0.5 * (edges[1:] + edges[:-1])
        band = np.cos(np.radians(edges[:-1])) - np.cos(np.radians(edges[1:]))
        lo, hi = (planes[0], planes[0] + 360.0) if t.periodic else (planes[0], planes[-1])
        n_a = int(np.ceil((hi - lo) / plane_step))
        plane_mid = lo + (np.arange(n_a) + 0.5) * (hi - lo) / n_a
        d_plane = np.radians(hi - lo) / n_a
        m = np.zeros(self.centres.shape[0])
        rows = max(1, (1 << 18) // n_a)
        for start in range(0, n_p, rows):
            sl = slice(start, start + rows)
            d = canonical_directions(mid[sl, None], plane_mid[None, :]) @ t.rotation.T
            weight = np.broadcast_to(band[sl, None] * d_plane, d.shape[:2]).reshape(-1)
            m += self.basis_matrix(d.reshape(-1, 3)).T @ weight
        return m

    def _fit(self, clean_below: float) -> tuple[np.ndarray, float]:
        from scipy.optimize import lsq_linear  # 0.4 s to import: only kernel-fit needs it

        f = self.samples.candela
        a = self.basis_matrix(self.centres)
        m = self._basis_integrals()
        scale = float(np.sqrt(np.mean(f ** 2))) or 1.0
        # The flux row: weight so that a 1e-4 relative flux error costs as much as the data misfit
        # of one sample at the noise level.
        mu = np.sqrt(f.size) / max(self.target_flux, 1e-30) * scale * 1e2
        noise = self.noise if self.noise >= clean_below else 0.0
        target = noise * np.sqrt(np.sum(f ** 2))

        def solve(lam: float) -> np.ndarray:
            rows = [a, sp.identity(f.size, format="csr") * lam, sp.csr_matrix(m[None, :] * mu)]
            rhs = np.concatenate([f, lam * f, [mu * self.target_flux]])
            res = lsq_linear(sp.vstack(rows, format="csr") / scale, rhs / scale,
                             bounds=(0.0, np.inf), lsmr_tol="auto", tol=1e-10,
                             max_iter=200)
            return res.x

        if noise == 0.0:
            lam = 1e-3
            return solve(lam), lam
        # Discrepancy principle: the largest lam whose misfit stays at the noise level.
        lo, hi = -3.0, 2.0  # log10 lam
        b_lo = solve(10 ** lo)
        if np.linalg.norm(a @ b_lo - f) >= target:
            return b_lo, 10 ** lo
        best, best_lam = b_lo, 10 ** lo
        for _ in range(7):
            mid = 0.5 * (lo + hi)
            b = solve(10 ** mid)
            if np.linalg.norm(a @ b - f) <= target:
                lo, best, best_lam = mid, b, 10 ** mid
            else:
                hi = mid
        return best, best_lam

    def flux(self) -> float:
        """Closed form: sum_j b_j m_j (the integrals of the normalised basis)."""
        if not hasattr(self, "_m"):
            self._m = self._basis_integrals()
        return float(self.coefficients @ self._m)
