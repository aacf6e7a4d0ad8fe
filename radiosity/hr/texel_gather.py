"""Indirect illuminance at lightmap texels: sparse exact gather + interpolation.

A lightmap has 10^5..10^6 texels and :func:`~radiosity.hr.gather.gather` costs about a millisecond per point, so
texels take the *sparse gather + interpolation* path. Indirect light varies slowly (direct light,
computed per texel elsewhere, carries the shadows) -- except where a surface meets another:
at the foot of a box on a floor it falls by a third within a few centimetres.

1. **Lattice.** The texels on a lattice of ``spacing`` texels (rows and columns multiple of it);
   then, coarse to fine (lattices ``spacing/2, spacing/4 .. 1``), every lattice texel with no
   sample of its own group within ``spacing`` texels -- so narrow charts and chart borders get
   samples too. Samples get the exact gather.
2. **Refinement**, where the light changes fast (texel counts relative to ``spacing``):
   * chart rims (a wall's foot, a room's corner) get a sample within ``spacing / 2`` of every
     rim texel;
   * geometry standing on a chart is found by the interpolation rays themselves (step 4: a texel
     cut off from one of its lattice samples), its foot as the texels next to a blocked
     neighbour; the foot gets a sample within ``spacing / 3`` of every foot texel, and every
     foot texel where the foot line turns (a box's corner) is sampled -- except on the dark side
     (under a closed box). Samples within ``spacing`` of such geometry use twice the shadow
     rays (4 rays per sender scatter there by ~1 %, up to 4 %);
   * then, up to 8 times, each pair of neighbouring samples whose linear extension (below)
     misses the other by more than ``4 tolerance`` (for a quadratic: ``tolerance`` at the
     midpoint) of the larger value -- of the texels' *total* illuminance when the caller passes
     their direct light, the error the user sees -- gets a sample at its midpoint -- down to neighbouring texels near standing
     geometry, to pairs ``spacing / 3`` apart elsewhere (finer pairs would chase the noise of
     the exact gather, ~1 % per texel under a desk), and at most ``budget`` times the
     lattice's samples (each pass at most half of what is left, the worst-resolved pairs
     first, so the finer pairs of a sharp contact are not starved by many mild ones).
3. **Interpolation** in texel coordinates (columns, rows), only between texels of the **same
   group** (the caller passes the lightmap chart of each texel): each sample carries a gradient
   fitted by least squares to its 12 nearest usable samples, and a texel blends the linear
   extensions ``E_i + g_i . (t - t_i)`` of its ``neighbours`` nearest samples with the modified
   Shepard weights of Franke & Little, ``w = ((R - d) / (R d))^2``, ``R`` the distance to the
   next-nearest sample (capped at ``3 spacing``). It is continuous, exact at the samples and
   reproduces linear variation -- plain Shepard (``interpolant="shepard"``) is flat at every
   sample, which shows as a staircase with the sample spacing.
4. **No leaks.** A neighbour counts only if its normal is within ``max_normal_angle`` of the
   texel's and the straight segment between the two surface points is unoccluded (one Embree ray
   per pair, both ends lifted off the surface): a partition standing on a floor chart cuts the
   floor's interpolation. A texel left with no usable neighbour tries 4x the neighbours, then
   gets its own exact gather.
5. **Buried texels.** A texel whose point lies inside a closed object standing on its surface
   (the floor under a desk leg: :func:`~radiosity.hr.texel_lattice.buried_texels`, probe rays
   that hit the backs of surfaces) has no visible light; it is not a sample of the surface a
   viewer sees, and a bilinear lookup just outside the object would blend its darkness (or
   whatever a gather from inside reads) in. With ``buried_nan=True`` such texels come back as NaN,
   for the caller to fill from their neighbours like gutters (:func:`radiosity.bake.MeshBake.image_from`).

The lattice and its refinement (steps 1, 2) are :mod:`radiosity.hr.texel_lattice`, the
interpolation and its visibility (steps 3, 4) :mod:`radiosity.hr.texel_interp`; the exact gather
at the samples is :func:`radiosity.hr.gather.gather`.
"""

from __future__ import annotations

import numpy as np

from ..quality import preset
from . import gather as point
from .texel_interp import (WORKERS, PairVisibility, blend, knn, sample_gradients,
                           shepard_weights)
from .texel_lattice import (FOOT_RADIUS, MAX_PASSES, MIN_PAIR, NEAR_GEOMETRY_RAYS, RIM_RADIUS,
                            RING8, TexelIndex, buried_texels, cover, foot_texels, group_coords,
                            pick_samples, rim_texels, unresolved_midpoints)

__all__ = ["gather_texels", "texel_spacing"]


def texel_spacing(sol, texel_size: float, quality="default") -> int:
    """Sample lattice step [texels] for :func:`gather_texels`: the preset's
    :attr:`~radiosity.quality.Quality.texel_spacing_fraction` x root-patch edge
    (:attr:`SolverMesh.target_length`) / ``texel_size`` [m], at least 1, at most 32."""
    fraction = preset(quality).texel_spacing_fraction
    if not (texel_size > 0):
        raise ValueError(f"texel_spacing: texel size must be > 0, got {texel_size!r}")
    edge = float(getattr(sol.mesh, "target_length", 0.0) or 0.0)
    k = fraction * edge / float(texel_size)
    return int(np.clip(np.floor(k), 1, 32))


def gather_texels(sol, points: np.ndarray, normals: np.ndarray, rows: np.ndarray,
                  cols: np.ndarray, group: np.ndarray, spacing: int = 8, neighbours: int = 4,
                  max_normal_angle: float = 30.0, info: dict | None = None,
                  interpolant: str = "linear", refine: bool = True, tolerance: float = 0.01,
                  budget: float = 2.0, exact=None, direct=None, buried_nan: bool = False,
                  floor: float | None = None, **gather_kw) -> np.ndarray:
    """Indirect illuminance [lux] at lightmap texels by sparse gather + interpolation (module doc).

    Parameters
    ----------
    sol : the :class:`~radiosity.hr.solver.RadiositySolution`.
    points (T, 3) [m], normals (T, 3) unit: each texel's surface point and the normal it faces.
    rows, cols (T,) int: the texel's image coordinates; group (T,) int: its interpolation group
        (the lightmap chart); values are interpolated only between texels of one group.
    spacing : sample lattice step [texels] (1 = exact gather at every texel).
    neighbours : samples blended per texel.
    max_normal_angle : [deg] neighbours whose normal differs more are not used.
    info : optional dict receiving ``samples`` (exact gathers at samples, refinement included),
        ``refined`` (of them, added by the refinement: ``rim`` + ``foot`` + ``bisected``),
        ``orphans`` (texels gathered exactly because no neighbour was usable), ``buried``
        (texels inside a closed object standing on the surface, module doc step 5) and ``rays``
        (interpolation visibility rays).
    interpolant : ``"linear"`` (default): each sample's value extended by its fitted gradient,
        so linear variation is reproduced; ``"shepard"``: the samples' values alone (modified
        Shepard: flat at every sample, a staircase with the sample spacing; no bisection).
    refine : add samples at chart rims, at the foot of geometry standing on the surface and
        where neighbouring samples disagree (module doc, step 2); False: the lattice only.
    tolerance : relative error of the linear blend at which a pair of samples is bisected
        (estimated from the samples' gradients); 0 turns bisection off.
    budget : bisection adds at most ``budget`` times the lattice's samples (the worst-resolved
        pairs first), so noise in the exact gather cannot make the cost run away.
    exact : the exact gather, ``exact(sol, points, normals, **gather_kw)`` (default
        :func:`radiosity.hr.gather.gather`; e.g. one split across Dask workers,
        :mod:`usdgonio.dgather`).
    direct : optional (T,) direct illuminance [lux] of the texels: ``tolerance`` is then relative
        to the total illuminance ``direct + indirect`` the texel receives, not to its indirect part
        alone (where indirect light is a tenth of the total, a 5 % indirect miss is 0.5 % of the
        answer).
    floor : [lux] added to a texel's own illuminance in what its ``tolerance`` counts against
        (the solve's :data:`~radiosity.hr.error_estimate.SURFACE_FLOOR` of the mean: where no
        light arrives a miss of a thousandth of a lux is no error anyone reads; a texel at the
        floor gets twice its own tolerance); default 1e-3 of the samples' median.
    buried_nan : return NaN at buried texels (module doc, step 5): no value, to be filled from the
        neighbours; False: every texel gets a value.
    gather_kw : passed to the exact gather for the samples (default ``n_rays=4``).
    """
    from scipy.spatial import cKDTree

    x = np.asarray(points, float).reshape(-1, 3)
    n = np.asarray(normals, float).reshape(-1, 3)
    T = len(x)
    rows = np.asarray(rows, np.int64).reshape(-1)
    cols = np.asarray(cols, np.int64).reshape(-1)
    group = np.asarray(group, np.int64).reshape(-1)
    if not (len(n) == len(rows) == len(cols) == len(group) == T):
        raise ValueError(f"gather_texels: {T} points, {len(n)} normals, {len(rows)} rows, "
                         f"{len(cols)} cols, {len(group)} groups: lengths differ")
    spacing = int(spacing)
    if spacing < 1:
        raise ValueError(f"gather_texels: spacing must be >= 1, got {spacing}")
    if neighbours < 1:
        raise ValueError(f"gather_texels: neighbours must be >= 1, got {neighbours}")
    if interpolant not in ("linear", "shepard"):
        raise ValueError(f"gather_texels: interpolant must be 'linear' or 'shepard', "
                         f"got {interpolant!r}")
    if not (tolerance >= 0):
        raise ValueError(f"gather_texels: tolerance must be >= 0, got {tolerance!r}")
    if not (budget >= 0):
        raise ValueError(f"gather_texels: budget must be >= 0, got {budget!r}")
    gather_kw.setdefault("n_rays", 4)
    exact = point.gather if exact is None else exact
    stats = {"samples": T, "refined": 0, "rim": 0, "foot": 0, "bisected": 0, "orphans": 0,
             "buried": 0, "rays": 0}
    ln = np.linalg.norm(n, axis=1)
    if T and (ln.min() <= 0 or not np.all(np.isfinite(ln))):
        raise ValueError("gather_texels: zero or non-finite normal")
    n = n / ln[:, None]
    if T == 0 or spacing == 1:      # every texel gathered exactly (but the buried ones)
        out = np.full(T, np.nan)
        keep = np.ones(T, bool)
        if buried_nan and T:
            keep[buried_texels(sol.occluders, x, n, np.arange(T))] = False
        if keep.any():
            out[keep] = exact(sol, x[keep], n[keep], **gather_kw)
        stats["buried"] = int(T - keep.sum())
        if info is not None:
            info.update(stats)
        return out
    cos_max = np.cos(np.radians(max_normal_angle))
    if direct is not None:
        direct = np.asarray(direct, float).reshape(-1)
        if len(direct) != T or not np.all(np.isfinite(direct)):
            raise ValueError(f"gather_texels: direct must be {T} finite values")
    cap = 3.0 * spacing
    vis = PairVisibility(sol, x, n)

    big = 8.0 * (float(max(np.ptp(rows), np.ptp(cols))) + 4.0 * spacing + 1.0)
    xyz = group_coords(rows, cols, group, big)
    sample = pick_samples(rows, cols, group, spacing, big)
    sid = np.flatnonzero(sample)
    n_lattice = len(sid)
    out = np.zeros(T)
    out[sid] = exact(sol, x[sid], n[sid], **gather_kw)
    tree = cKDTree(xyz[sid])

    # every texel's neighbours among the lattice samples; a texel cut off from one of them has
    # geometry standing on its surface within reach
    q0 = np.flatnonzero(~sample)
    s0, d0, R0 = knn(tree, sid, xyz, q0, neighbours, cap)
    w0, cut = shepard_weights(vis, n, group, q0, s0, d0, R0, cos_max)
    flagged = q0[cut]

    near_geometry = np.zeros(T, bool)
    if len(flagged):
        dd, _ = cKDTree(xyz[flagged]).query(xyz, k=1, distance_upper_bound=spacing + 1e-9,
                                            workers=WORKERS)
        near_geometry = np.isfinite(dd)
    # inside a closed object standing on the surface: only near such geometry (every pair of a
    # buried texel, or of its neighbours with a buried sample, is blocked)
    buried = np.zeros(T, bool)
    if buried_nan:
        buried[buried_texels(sol.occluders, x, n, np.flatnonzero(near_geometry))] = True
    fine_kw = dict(gather_kw, n_rays=min(16, NEAR_GEOMETRY_RAYS * int(gather_kw["n_rays"])))
    refined = 0

    def add(new, why):
        """Exact samples at texels ``new``; counted in ``stats[why]``."""
        nonlocal sid, tree, refined
        new = new[~sample[new]]
        stats[why] += int(len(new))
        if not len(new):
            return
        fine = near_geometry[new]
        for sel, kw in ((new[fine], fine_kw), (new[~fine], gather_kw)):
            if len(sel):
                out[sel] = exact(sol, x[sel], n[sel], **kw)
        sample[new] = True
        refined += len(new)
        sid = np.flatnonzero(sample)
        tree = cKDTree(xyz[sid])

    index = TexelIndex(rows, cols, group) if refine else None
    if refine:
        # chart rims: the light changes fastest where a surface meets another (a wall's foot)
        rim = rim_texels(n, rows, cols, group, index, cos_max)
        add(cover(vis, xyz, rim, sid, max(1, int(round(RIM_RADIUS * spacing)))), "rim")
    if refine and len(flagged):
        # the foot of geometry standing on the surface: texels next to a blocked neighbour,
        # among those within one texel of a cut-off texel
        t = np.repeat(flagged, len(RING8) + 1)
        o = np.tile(np.vstack([[0, 0], RING8]), (len(flagged), 1))
        near = index.find(rows[t] + o[:, 0], cols[t] + o[:, 1], group[t])
        foot, count = foot_texels(vis, n, rows, cols, group, index,
                                   np.unique(near[near >= 0]), cos_max)
        # the dark side (under a closed box) needs no samples: drop foot texels whose usable
        # first-pass neighbours are all dark
        dark_lux = 1e-3 * float(np.median(out[sample]))
        pos = np.full(T, -1, np.int64)
        pos[q0] = np.arange(len(q0))
        pf = pos[foot]
        m = pf >= 0
        wf, sf = w0[pf[m]], s0[pf[m]]
        dark = np.zeros(len(foot), bool)
        dark[m] = (wf > 0).any(1) & (np.where(wf > 0, out[sf], 0.0).max(1) <= dark_lux)
        foot, count = foot[~dark], count[~dark]
        # where the foot line turns (a box's corner) the light changes within a texel
        add(cover(vis, xyz, foot[count != 3], sid, 1), "foot")
        add(cover(vis, xyz, foot, sid, max(1, int(round(FOOT_RADIUS * spacing)))), "foot")

    g = None
    # bisection: down to neighbouring texels near geometry standing on the surface (contact
    # shadows are sharp there), to MIN_PAIR * spacing elsewhere (the light's own gradients are
    # no sharper, and finer pairs would chase the exact gather's noise); at most ``budget``
    # times the lattice's samples
    min_pair = np.where(near_geometry, 1.5, max(1.5, MIN_PAIR * spacing))
    most = int(np.ceil(budget * n_lattice))
    if interpolant == "linear":
        for it in range(MAX_PASSES + 1):
            g, b, okb = sample_gradients(vis, xyz, n, group, sid, out, tree, cos_max)
            if not refine or tolerance <= 0 or it == MAX_PASSES:
                break
            # the miss counts against the texel's total illuminance when its direct part is known
            scale = out if direct is None else out + direct
            miss_floor = (1e-3 * float(np.median(scale[sid])) if floor is None
                          else 4.0 * tolerance * float(floor))
            new, ratio = unresolved_midpoints(xyz, rows, cols, group, index, sid, out, g, b,
                                               okb, tree, tolerance, miss_floor, min_pair,
                                               scale=scale)
            keep = ~sample[new]
            new, ratio = new[keep], ratio[keep]
            room = most - stats["bisected"]
            if it < MAX_PASSES - 1:
                room = (room + 1) // 2              # keep half for the finer pairs
            if len(new) > room:                     # the worst-resolved first
                new = new[np.argsort(-ratio, kind="stable")[:max(room, 0)]]
            if not len(new):
                break
            add(new, "bisected")

    # final blend over the final samples; texels whose neighbours did not change keep their
    # first-pass weights
    q = np.flatnonzero(~sample)
    if len(q):
        if refined:
            s, d, R = knn(tree, sid, xyz, q, neighbours, cap)
            pos = np.full(T, -1, np.int64)
            pos[q0] = np.arange(len(q0))
            same = np.all(s0[pos[q]] == s, axis=1)
            w = np.zeros(s.shape)
            w[same] = w0[pos[q[same]]]
            ch = np.flatnonzero(~same)
            if len(ch):
                w[ch], _ = shepard_weights(vis, n, group, q[ch], s[ch], d[ch], R[ch], cos_max)
        else:
            s, w = s0, w0
        orphan = blend(out, xyz, sid, g, q, s, w)
        if len(orphan) and len(sid) > neighbours:
            # second chance with more neighbours (dense samples across a wall can crowd out
            # the usable ones), then the exact gather
            s, d, R = knn(tree, sid, xyz, orphan, min(4 * neighbours, len(sid) - 1), 4.0 * cap)
            w, _ = shepard_weights(vis, n, group, orphan, s, d, R, cos_max)
            orphan = blend(out, xyz, sid, g, orphan, s, w)
        if buried_nan:
            orphan = orphan[~buried[orphan]]        # filled by the caller: no gather
        if len(orphan):
            out[orphan] = exact(sol, x[orphan], n[orphan], **gather_kw)
        stats["orphans"] = int(len(orphan))
    if buried_nan:
        out[buried] = np.nan
    stats["buried"] = int(buried.sum())
    stats.update(samples=int(sample.sum()), refined=int(refined), rays=int(vis.rays))
    if info is not None:
        info.update(stats)
    return out
