"""Kernel-weighted local polynomial reconstruction (moving least squares on the sphere).

The paper's normalised kernel sum ``F(X) = sum_i F_i K_i(X) / sum_i K_i(X)`` is the order-0 case
of moving least squares: at every query X it fits a constant to the measurements, weighted by
their kernels. Fitting a polynomial of order 1 or 2 around X instead keeps the
locality and the igloo index of the kernel method and adds what order 0 lacks (coordinates are
the table's own angles around X, so that grid lines stay parallel however anisotropic the grid):

* it reproduces linear (order 1) or quadratic (order 2) variation exactly, so on clean data the
  error is O(h^2) or O(h^3) rather than O(h) (Shepard's flat spots and blur);
* over a support of several samples it averages measurement noise instead of interpolating it;
* the value is ``F(X) = sum_i F_i S_i(X)``: one locally supported shape function per
  measurement, built from the paper's kernel profile, evaluated from one igloo cell's list.

Weights are the kernel of :mod:`radiosity.gonio.kernels` on an elliptical support from the local
grid spacing, ``w = (1 - q)^k`` with ``q = (u/h_plane)^2 + (v/h_polar)^2`` and
``h = support * spacing``; degree k >= 2 makes the weights C1, hence the fit C1 wherever it
is positive (it is clamped at 0; the node residual added back below is continuous, kinked on
the grid lines like the bilinear interpolant, at the residual's scale). The support is chosen per table from the measurements
themselves, along each grid direction: on a clean table by predicting every other node along
each direction from the rest, i.e. between the nodes
(:meth:`LocalPolynomialModel._cross_validate_between`), on a noisy one by Stein's unbiased
risk estimate (:meth:`LocalPolynomialModel._risk`): clean tables get small supports, noisy
ones more smoothing, and a coarse-azimuth grid is smoothed along its fine polar lines more
than across its planes.

A rotationally symmetric table (one plane) is smoothed along its one axis instead
(:mod:`radiosity.gonio.axial`): the 2-D fit would spend its support on the redundant azimuth.

Flux: the model's own integral (:meth:`LocalPolynomialModel.flux`), its estimate of the true
distribution's flux; the solver's tabulated fast path keeps it exactly
(:class:`~radiosity.gonio.tabulated.TabulatedModel`). ``preserve_flux=True`` scales the model
to the table's flux instead (:meth:`AngularTable.flux`, the integral of the bilinear
interpolant a photometric report states); ``bench/photometry`` measures both against the true
flux, and the table's is the less accurate on coarse grids (a cos^20 beam on 5 deg steps: the
table's flux 1.3 % above the truth's, the model's 0.1 %).

Measured nodes: moving least squares approximates - a quadratic over several samples does not
pass through them, and on real files it left measured nodes of clean tables 3-9 % off. What
the fit leaves at the nodes, ``r = F_i - fit(X_i)``, is added back by interpolating it
bilinearly on the table's grid (one step of iterated approximate moving least squares, made
exact): a clean table's model passes through every node. On a noisy table a residual within
the noise is what the smoothing removed; only its part beyond :data:`NODE_BAND` noise standard
deviations (``noise x F_i``) contradicts the noise model - a beam edge, a cut-off, a peak the
support was too wide for - and only that part is restored (soft threshold), so the model stays
within that band of every measurement.

Cut-offs: a polynomial fitted across the edge of a beam or the horizon of a downlight (a hinge
where the intensity reaches 0) rings. Where dark samples (below 0.1 % of the peak) carry part of
a query's weight, the reconstruction blends continuously into the bilinear interpolant, which is
exact at a hinge and keeps dark regions dark; it is fully bilinear once a third of the weight is
dark.
"""

from __future__ import annotations

import numpy as np

from .axial import AxialSmoother
from .bilinear import BilinearModel, bilinear_lookup
from .igloo import IglooIndex
from .kernels import _PairwiseModel, estimate_noise
from .model import integrate_sphere
from .samples import SampleSet, table_samples
from .table import AngularTable

__all__ = ["LocalPolynomialModel", "CANDIDATES", "NODE_BAND"]

#: (order, support in grid steps) tried by the cross-validation, cheapest first. The narrowest is
#: 1.75 steps: half-way between two nodes a support of 1.5 steps reaches only those two along
#: that direction (the third lies on its edge, weight 0), so the quadratic there is held by the
#: ridge alone - exact at the nodes, linear and kinked between them. Leave-one-out and Stein's
#: estimate score only the nodes, where it looks best; between the planes it costs: the corpus's
#: every-other-plane hold-out was 7.30 with it, 5.85 without (x1e-3 of the peak, median of 46
#: files; bilinear 7.31).
CANDIDATES: tuple[tuple[int, float], ...] = (
    (2, 1.75), (2, 2.0), (2, 2.5), (2, 3.0), (2, 3.5), (2, 4.0),
)
#: Ridge on the linear and quadratic coefficients, relative to the weight sum, in coordinates
#: scaled to unit weighted spread: negligible where the neighbourhood determines a coefficient,
#: decisive where it does not (e.g. samples on only two planes of a coarse-azimuth file, where
#: u^2 cannot be told from a constant) - the fit then degrades continuously to lower order.
_RIDGE_LINEAR = 1e-4
_RIDGE_QUADRATIC = 1e-2
_DARK = 1e-3  # samples below this fraction of the peak are "dark" (beyond a cut-off)
_MAX_SCORED = 4000  # nodes scored by the cross-validation at most
_CLEAN_NOISE = 0.005  # relative noise below which a table is treated as clean
_CLEAN_TIE = 0.02  # a clean table's wider support must score this much better to be chosen
_HOLDOUT_MIN_NODES = 5  # distinct nodes an axis needs for a clean table's every-other hold-out
_BLEND_GAIN = 3.0  # dark weight share at which the bilinear interpolant takes over entirely
#: A noisy table's model stays within this many noise standard deviations of every measurement
#: (pure noise lies beyond 2 sigma at 4.6 % of the nodes; the part restored there is ~1 % of
#: the noise variance).
NODE_BAND = 2.0


def _monomials(u: np.ndarray, v: np.ndarray, order: int) -> np.ndarray:
    """(n, m) polynomial basis of order 1 or 2 in local coordinates: 1, u, v[, u^2, uv, v^2]."""
    cols = [np.ones_like(u), u, v]
    if order >= 2:
        cols += [u * u, u * v, v * v]
    return np.stack(cols, axis=1)


class LocalPolynomialModel(_PairwiseModel):
    """Moving least squares with the paper's kernel as weight (see module doc).

    Parameters
    ----------
    table : the measurement.
    order, support : polynomial order (0, 1 or 2) and support half-width in grid steps (one
        number, or a pair: along planes, along the polar angle); ``None`` chooses both from
        the data (see :meth:`_cross_validate`).
    degree : k of the weight profile (1 - q)^k; k >= 2 for a C1 distribution.
    preserve_flux : scale globally so that the flux equals the table's (see the module doc).
    honour_nodes : restore the residual at the measured nodes (see the module doc); off only
        for the hold-out models the support is chosen with.
    """

    name = "kernel"
    #: 2: rotational tables smoothed along their axis (:mod:`.axial`), supports per direction;
    #: 3: supports from 1.75 steps, noisy lines scored between their nodes too
    #: 4: clean tables' supports from every-other-node hold-outs (between the nodes)
    #: 5: the residual at the nodes restored (all of it on clean tables, beyond the noise band
    #: on noisy ones)
    version = 5

    def __init__(self, table: AngularTable, order: int | None = None,
                 support: float | None = None, degree: int = 3, preserve_flux: bool = False,
                 honour_nodes: bool = True):
        super().__init__(table)
        if degree < 2:
            raise ValueError("kernel degree must be >= 2 for a C1 distribution")
        if (order is None) != (support is None):
            raise ValueError("give both order and support, or neither (cross-validated)")
        if order is not None and order not in (0, 1, 2):
            raise ValueError("order must be 0, 1 or 2")
        if support is not None and np.min(support) < 1.0:
            raise ValueError("support must be >= 1 grid step, else the reconstruction has holes")
        self.degree = int(degree)
        self.noise = estimate_noise(table, mirror_pole=True)
        self._bilinear = BilinearModel(table)
        self.scale = 1.0
        self.axial = None
        if table.periodic and table.plane_deg.size == 2:
            # one plane, rotationally symmetric: smoothed along its one axis (module axial)
            if order is not None and order != 2:
                raise ValueError("a rotationally symmetric table is fitted with order 2")
            self.axial = AxialSmoother(np.radians(table.polar_deg), table.candela[0],
                                       self.noise, support, self.degree, _CLEAN_NOISE)
            self.order, self.support = 2, self.axial.support
            self.cv_scores = {(2, s): v for s, v in self.axial.scores.items()}
        else:
            self.samples: SampleSet = table_samples(table)
            self.centres = self.samples.directions
            self.values = self.samples.candela
            self._dark = (self.values <= _DARK * self.values.max()).astype(float)
            if order is None:
                order, support = self._cross_validate()
            else:
                self.cv_scores = {}
            self.order = int(order)
            self.support = support if np.ndim(support) else float(support)
            self._configure(self.order, self.support)
        self._residual = self._node_residual() if honour_nodes else None
        self._flux = None
        if preserve_flux:
            unscaled = self.flux()
            if unscaled > 0:
                self.scale, self._flux = table.flux() / unscaled, table.flux()

    # -------------------------------------------------------------------------- set-up
    def _configure(self, order: int, support) -> None:
        """Set the fit's order and support: grid steps, one number or (along planes, along
        the polar angle)."""
        s_plane, s_polar = np.broadcast_to(np.asarray(support, dtype=float), (2,))
        s = self.samples
        c = self.centres @ self.table.rotation  # canonical
        self._theta = np.arccos(np.clip(-c[:, 2], -1.0, 1.0))
        self._phi = np.arctan2(c[:, 1], c[:, 0])
        sin_t = np.sin(self._theta)
        pole = sin_t < 1e-9
        # plane spacing as an angle (the sample set holds it as an arc); a pole is on every plane
        plane_gap = np.where(pole, np.pi, s.plane_step / np.where(pole, 1.0, sin_t))
        self._inv_h = np.stack([1.0 / (s_plane * plane_gap), 1.0 / (s_polar * s.polar_step)], 1)
        self._pole = pole
        theta_reach = s_polar * s.polar_step
        phi_reach = np.minimum(s_plane * plane_gap, np.pi)
        phi_reach[pole] = np.pi
        self.index = IglooIndex.from_angular_boxes(
            self._theta, theta_reach, np.mod(self._phi, 2 * np.pi), phi_reach,
            self.table.rotation, ring_height=float(np.clip(np.median(theta_reach) / 2,
                                                           np.radians(0.1), np.radians(10))))
        self._fit_order = order

    def _node_residual(self) -> np.ndarray | None:
        """Residual [cd] at the table's nodes to add back (shape of ``table.candela``), or
        None where there is none: ``F_i - fit(X_i)``, soft-thresholded at :data:`NODE_BAND`
        noise standard deviations on a noisy table."""
        t = self.table
        if self.axial is not None:
            smooth = np.broadcast_to(self.axial(np.radians(t.polar_deg)), t.candela.shape)
        else:
            smooth = self._smooth(t.node_directions().reshape(-1, 3)).reshape(t.candela.shape)
        r = t.candela - smooth
        if self.noise >= _CLEAN_NOISE:
            band = NODE_BAND * self.noise * t.candela
            r = np.sign(r) * np.maximum(np.abs(r) - band, 0.0)
        return r if np.any(r) else None

    def _cross_validate(self) -> tuple[int, float]:
        """The (order, support) of :data:`CANDIDATES` with the least estimated error.

        A clean table (noise below :data:`_CLEAN_NOISE`) whose two axes have at least
        :data:`_HOLDOUT_MIN_NODES` nodes each is scored between its nodes
        (:meth:`_cross_validate_between`); otherwise every candidate is scored by :meth:`_risk`.

        Those scores are all taken on the same nodes (poles excepted: a pole left out is
        extrapolated from one side of the chart; dark nodes excepted; at most :data:`_MAX_SCORED`, seeded), as the
        model evaluates there: where dark samples share the weight, the fit blended into the
        bilinear interpolant, which at a node is the node's own value. Each node counts for
        the solid angle it stands for, since the error that matters is over the sphere.
        """
        if self.noise < _CLEAN_NOISE:
            folds = [_EveryOther(self, axis) for axis in (0, 1)]
            if all(f.usable for f in folds):
                return self._cross_validate_between(folds)
        rng = np.random.default_rng(0)
        # dark nodes excepted: there every candidate is the bilinear interpolant, and leaving
        # out a node at a hinge (the horizon of a downlight) tests nothing but the hinge
        scored = np.flatnonzero(~self._pole_samples() & (self._dark == 0))
        if scored.size > _MAX_SCORED:
            scored = np.sort(rng.choice(scored, _MAX_SCORED, replace=False))
        self._scored = scored
        s = self.samples
        self._scored_area = s.polar_step[scored] * s.plane_step[scored]
        self._scored_linear_loo = _linear_loo(self.table, s.node_index[scored])
        self.cv_scores = {c: self._risk(*c) for c in CANDIDATES}
        order, support = min(self.cv_scores, key=self.cv_scores.get)
        # then the support along each angular direction on its own (the grid's two steps and
        # the distribution's two widths differ): one pass over each axis, the other held
        steps = sorted({c[1] for c in CANDIDATES})
        best = (support, support)
        for axis in (1, 0):
            for step in steps:
                trial = (step, best[1]) if axis == 0 else (best[0], step)
                if (order, trial) not in self.cv_scores:
                    self.cv_scores[order, trial] = self._risk(order, trial)
                if self.cv_scores[order, trial] < self.cv_scores.get((order, best),
                                                                    self.cv_scores[order, support]):
                    best = trial
        return order, best if best[0] != best[1] else support

    def _cross_validate_between(self, folds: list["_EveryOther"]) -> tuple[int, float]:
        """A clean table's supports, each direction's from predicting every other node along it.

        ``folds[axis]`` (0: along the planes, 1: along the polar angle) holds every other node
        of that axis out and scores a candidate by the error of the model of the rest at them:
        half-way between its nodes, where a clean table's error is. Leave-one-out (at a node,
        across the two-step gap its removal leaves) was measured to prefer wider polar supports
        than the best: on the bench's clean lobe on the irregular grid it chose 3 polar steps,
        nRMS 7.60e-3, above bilinear's 7.57e-3; 1.75 steps gives 6.82e-3. The hold-out sees
        the bias at twice the grid step; a support's error there ranks as it does on the full
        grid (the error of a quadratic fit scales with the step, the support is in steps).
        A candidate is scored by both folds (the sum of their mean squared errors): a support
        along one direction also changes the fit across the other, and a fold whose reduced
        axis no longer resolves the distribution (4 planes of 90 deg) scores every support of
        that axis alike - judged alone it was measured to pick 4 plane steps on a floodlight's
        8 planes, 10x bilinear's error between its polar nodes. Each axis in turn, the other
        held, twice (each best depends a little on the other); along each, the narrowest
        support scoring within :data:`_CLEAN_TIE` of the least (the clean prior is
        interpolation; scores within a few per cent are the estimate's noise: on the corpus's
        flattest ones they picked 4 polar steps at twice the narrowest's error). ``cv_scores`` holds
        ``(order, support): RMS [cd]`` of the two folds.
        """
        steps = sorted({c[1] for c in CANDIDATES})
        best = [steps[0], steps[0]]
        self.cv_scores = {}

        def score(trial: tuple) -> float:
            key = (2, trial if trial[0] != trial[1] else trial[0])
            if key not in self.cv_scores:
                self.cv_scores[key] = float(np.sqrt(sum(f.score(trial) ** 2 for f in folds)))
            return self.cv_scores[key]

        for _ in range(2):
            for axis in (1, 0):
                scores = {st: score(tuple(best[:axis] + [st] + best[axis + 1:])) for st in steps}
                least = min(scores.values())
                best[axis] = min(st for st in steps if scores[st] <= (1 + _CLEAN_TIE) * least)
        return 2, (best[0], best[1]) if best[0] != best[1] else best[0]

    def _pole_samples(self) -> np.ndarray:
        c = self.centres @ self.table.rotation
        return np.abs(c[:, 2]) > 1.0 - 1e-12

    def _risk(self, order: int, support) -> float:
        """Estimated RMS error [cd] of one (order, support) at the scored measurements.

        From the model's residuals r and self-influences H (the hat-matrix diagonal) there:

        * no measurable noise (below :data:`_CLEAN_NOISE`; only for an axis too short for
          :meth:`_cross_validate_between`): the error is bias, which leave-one-out sees: ``r / (1 - H)`` (exact for local least squares), and for the
          blended part linear interpolation across the gap the left-out node leaves;
        * noisy data: Stein's unbiased risk estimate ``r^2 + 2 s^2 H - s^2`` with
          ``s = noise x value`` (:func:`~radiosity.gonio.kernels.estimate_noise`): bias plus the
          noise passed through. Leave-one-out would score a prediction across a two-step gap and
          reward small supports whose quadratic through noisy samples is worse *between* the
          nodes than linear interpolation.

        Both are averaged with the nodes' solid angles as weights.
        """
        self._configure(order, support)
        idx = self._scored
        if idx.size == 0:
            return 0.0
        fit, dark_share, h_fit = self._fit(self.centres[idx], influence_of=idx)
        blend = np.clip(_BLEND_GAIN * dark_share, 0.0, 1.0)
        r = (1 - blend) * (fit - self.values[idx])
        a = self._scored_area / self._scored_area.sum()
        if self.noise < _CLEAN_NOISE:
            loo = r / np.maximum(1.0 - h_fit, 1e-6) + blend * self._scored_linear_loo
            return float(np.sqrt(np.sum(a * loo ** 2)))
        influence = (1 - blend) * h_fit + blend
        var = (self.noise * self.values[idx]) ** 2
        risk = np.sum(a * (r ** 2 + 2 * var * influence - var))
        return float(np.sqrt(max(risk, 0.0)))

    # -------------------------------------------------------------------------- evaluation
    def _fit(self, directions: np.ndarray, influence_of: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MLS value (before clamping and flux scale) at unit directions (n, 3), the share of the
        weight that falls on dark samples (cut-off neighbourhoods), and - for queries at samples
        ``influence_of`` - the self-influence: the weight of that sample (or of its ring of
        copies, for a rotational file) in the fitted value, the diagonal of the hat matrix.

        Coordinates are the table's own angles around the query, (u, v) = (plane - plane_q,
        polar - polar_q): grid lines stay parallel however anisotropic the grid, as bilinear
        interpolation assumes.
        """
        out = np.zeros(directions.shape[0])
        dark_share = np.zeros(directions.shape[0])
        influence = np.zeros(directions.shape[0])
        order = self._fit_order
        c = directions @ self.table.rotation
        theta_q = np.arccos(np.clip(-c[:, 2], -1.0, 1.0))
        phi_q = np.arctan2(c[:, 1], c[:, 0])
        for sl, q, k in self._pair_blocks(directions):
            n = sl.stop - sl.start
            a = np.where(self._pole[k], 0.0,
                         np.mod(self._phi[k] - phi_q[sl][q] + np.pi, 2 * np.pi) - np.pi)
            b = self._theta[k] - theta_q[sl][q]
            w = np.clip(1.0 - (a * self._inv_h[k, 0]) ** 2 - (b * self._inv_h[k, 1]) ** 2,
                        0.0, None) ** self.degree
            keep = w > 0
            q, k, w, a, b = q[keep], k[keep], w[keep], a[keep], b[keep]
            wsum = np.bincount(q, weights=w, minlength=n)
            dark = np.bincount(q, weights=w * self._dark[k], minlength=n)
            sw = np.where(wsum > 0, wsum, 1.0)
            dark_share[sl] = np.where(wsum > 0, dark / sw, 0.0)
            if order == 0:
                num = np.bincount(q, weights=w * self.values[k], minlength=n)
                out[sl] = np.where(wsum > 0, num / sw, 0.0)
                if influence_of is not None:
                    own = k == influence_of[sl][q]
                    influence[sl] = np.bincount(q[own], weights=w[own], minlength=n) / sw
                continue
            # per-query scaling of the coordinates, for conditioning (the fit is affine invariant)
            sa = np.sqrt(np.bincount(q, weights=w * a * a, minlength=n) / sw)
            sb = np.sqrt(np.bincount(q, weights=w * b * b, minlength=n) / sw)
            sa = np.where(sa > 0, sa, 1.0)
            sb = np.where(sb > 0, sb, 1.0)
            p = _monomials(a / sa[q], b / sb[q], order)
            m = p.shape[1]
            outer = (p[:, :, None] * p[:, None, :]).reshape(-1, m * m) * w[:, None]
            gram = np.zeros((n, m * m))
            _segment_sum(gram, q, outer)
            rhs = np.zeros((n, m))
            _segment_sum(rhs, q, p * (w * self.values[k])[:, None])
            gram = gram.reshape(n, m, m)
            ridge = np.array([0.0, _RIDGE_LINEAR, _RIDGE_LINEAR] + [_RIDGE_QUADRATIC] * (m - 3))
            idx = np.arange(m)
            gram[:, idx, idx] += sw[:, None] * ridge[None, :]
            gram[wsum == 0] = np.eye(m)
            coef = np.linalg.solve(gram, rhs[:, :, None])[:, 0, 0]
            out[sl] = np.where(wsum > 0, coef, 0.0)
            if influence_of is not None:
                # row 0 of the inverse Gram matrix: d(value)/d(y_j) = w_j (G^-1 p_j)_0
                row0 = np.linalg.solve(gram, np.eye(m)[None, :, :1].repeat(n, 0))[:, :, 0]
                own = k == influence_of[sl][q]
                h = w[own] * np.einsum("ij,ij->i", p[own], row0[q[own]])
                influence[sl] = np.bincount(q[own], weights=h, minlength=n)
        return out, dark_share, influence

    def flux(self) -> float:
        """Luminous flux [lm]: the table's (:meth:`AngularTable.flux`) with ``preserve_flux``,
        else for a rotational table ``2 pi int I(gamma) sin(gamma) d gamma``
        (midpoint rule on 0.02 deg steps), otherwise the integral over the sphere
        (:func:`~radiosity.gonio.model.integrate_sphere`), the quadrature the scale to the
        table's flux is computed with."""
        if self._flux is None:  # computed once: the tabulated path asks for it again
            if self.axial is None:
                self._flux = integrate_sphere(self, self.table)
            else:
                lo, hi = np.radians(self.table.polar_deg[[0, -1]])
                edges = np.linspace(lo, hi, int(np.ceil(np.degrees(hi - lo) / 0.02)) + 1)
                band = np.cos(edges[:-1]) - np.cos(edges[1:])
                self._flux = float(2 * np.pi * self.scale * np.sum(
                    self._line(0.5 * (edges[1:] + edges[:-1])) * band))
        return self._flux

    def _line(self, polar_rad: np.ndarray) -> np.ndarray:
        """A rotational table's intensity [cd] at polar angles [rad], unscaled."""
        f = self.axial(polar_rad)
        if self._residual is not None:
            f = np.maximum(f + np.interp(np.degrees(polar_rad), self.table.polar_deg,
                                         self._residual[0]), 0.0)
        return f

    def _smooth(self, directions: np.ndarray) -> np.ndarray:
        """The 2-D fit [cd], blended into bilinear interpolation where dark, unscaled."""
        fit, dark_share, _ = self._fit(directions)
        blend = np.clip(_BLEND_GAIN * dark_share, 0.0, 1.0)
        f = np.maximum(fit, 0.0)
        if np.any(blend > 0):
            near = blend > 0
            f[near] = (1 - blend[near]) * f[near] + blend[near] * self._bilinear(directions[near])
        return f

    def _evaluate(self, directions: np.ndarray) -> np.ndarray:
        t = self.table
        if self.axial is not None:
            polar, _ = t.table_angles(directions)
            f = self._line(np.radians(polar))
        else:
            f = self._smooth(directions)
            if self._residual is not None:
                polar, plane = t.table_angles(directions)
                f = np.maximum(f + bilinear_lookup(t.polar_deg, t.plane_deg, self._residual,
                                                   polar, plane), 0.0)
        f = self.scale * f
        f[~t.in_domain(directions)] = 0.0
        return f


class _EveryOther:
    """Every other node along one axis of a table held out (the axis's ends kept, and for a
    periodic table its first plane), the order-2 model of the rest to predict them with.

    ``usable``: the axis has at least :data:`_HOLDOUT_MIN_NODES` distinct nodes. Scored: the
    held nodes that are lit (above :data:`_DARK` of the peak) and not a pole (a pole is on
    every plane), at most :data:`_MAX_SCORED` (seeded), each with the solid angle it stands
    for (:meth:`AngularTable.node_weights`).
    """

    def __init__(self, model: "LocalPolynomialModel", axis: int):
        t = model.table
        n = t.polar_deg.size if axis == 1 else t.plane_deg.size - int(t.periodic)
        self.usable = n >= _HOLDOUT_MIN_NODES
        if not self.usable:
            return
        keep_polar = np.ones(t.polar_deg.size, bool)
        keep_plane = np.ones(t.plane_deg.size, bool)
        keep = keep_polar if axis == 1 else keep_plane
        keep[:] = np.arange(keep.size) % 2 == 0
        keep[-1] = True
        reduced = AngularTable(t.polar_deg[keep_polar], t.plane_deg[keep_plane],
                               t.candela[np.ix_(keep_plane, keep_polar)], t.rotation, t.periodic)
        held = ~np.outer(keep_plane, keep_polar)
        if t.periodic:
            held[-1] = False  # the repeated first plane
        pole = np.isclose(t.polar_deg, 0.0) | np.isclose(t.polar_deg, 180.0)
        held &= ~pole[None, :] & (t.candela > _DARK * t.candela.max())
        idx = np.flatnonzero(held)
        if idx.size > _MAX_SCORED:
            idx = np.sort(np.random.default_rng(0).choice(idx, _MAX_SCORED, replace=False))
        self.directions = t.node_directions().reshape(-1, 3)[idx]
        self.values = t.candela.reshape(-1)[idx]
        self.weights = t.node_weights().reshape(-1)[idx]
        self.usable = idx.size > 0
        self.model = LocalPolynomialModel(reduced, order=2, support=CANDIDATES[0][1],
                                          degree=model.degree, honour_nodes=False)

    def score(self, support) -> float:
        """Solid-angle-weighted RMS error [cd] at the held nodes of the model of the rest with
        ``support`` (steps of the reduced grid: one number or (along planes, along polar))."""
        self.model._configure(2, support)
        err = self.model._evaluate(self.directions) - self.values
        return float(np.sqrt(np.sum(self.weights * err ** 2) / np.sum(self.weights)))


def _linear_loo(table: AngularTable, nodes: np.ndarray) -> np.ndarray:
    """Residual of grid nodes (plane, polar index pairs) against linear interpolation along
    their polar line between the two neighbours; 0 at the ends of the line."""
    j, i = nodes[:, 0], nodes[:, 1]
    x, cd = table.polar_deg, table.candela
    inner = (i > 0) & (i < x.size - 1)
    lo, hi = np.clip(i - 1, 0, None), np.clip(i + 1, None, x.size - 1)
    t = np.where(inner, (x[i] - x[lo]) / np.where(inner, x[hi] - x[lo], 1.0), 0.0)
    return np.where(inner, cd[j, i] - ((1 - t) * cd[j, lo] + t * cd[j, hi]), 0.0)


def _segment_sum(out: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """``out[rows[i]] += values[i]`` for rows sorted ascending (as igloo pairs are)."""
    if rows.size == 0:
        return
    starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
    out[rows[starts]] += np.add.reduceat(values, starts, axis=0)
