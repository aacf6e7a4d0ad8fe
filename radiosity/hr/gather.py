"""Final gather: indirect illuminance at arbitrary points (texels, sensors) from the hierarchy.

Each query point ``x`` (normal ``n``) is its own zero-size receiver. It walks the cluster tree and
the element quadtrees (Barnes-Hut: a node is used whole when ``radius < theta * distance``,
otherwise opened; element leaves are always used) and sums ``F(x -> sender) * V * B_sender``:

* **Smooth.** ``F`` is the exact point-to-triangle form factor for element senders (a continuous
  function of ``x``), so the result does not jump at the receiving surface's element borders --
  the receiver's own discretisation is never used.
* **No leaks.** Visibility is traced from ``x`` itself (rays to stratified points on each sender,
  weighted by the point kernel ``cos cos / r^2``), so a point behind a thin wall or next to a
  T-junction only sees what it really sees; senders behind ``x``'s tangent plane, or facing away,
  contribute nothing. Partly visible senders are opened and traced again (``vis_refine`` times).
* **Deterministic.** The ray pattern on a sender is fixed (no random rotation), so neighbouring
  texels see the same samples and shadows of indirect light come out coherent, not noisy.

Lightmap texels (:func:`gather_texels`)
---------------------------------------
A lightmap has 10^5..10^6 texels and :func:`gather` costs about a millisecond per point, so
texels take the *sparse gather + interpolation* path. Indirect light varies slowly (direct light,
computed per texel elsewhere, carries the shadows):

1. **Samples.** The texels on a lattice of ``spacing`` texels (rows and columns multiple of it);
   then, coarse to fine (lattices ``spacing/2, spacing/4 .. 1``), every lattice texel with no
   sample of its own group within ``spacing`` texels -- so narrow charts and chart borders get
   samples too. Samples get the exact :func:`gather`.
2. **Interpolation** in texel coordinates (columns, rows), only between texels of the **same
   group** (the caller passes the lightmap chart of each texel): modified Shepard (Franke & Little)
   over the ``neighbours`` nearest samples, ``w = ((R - d) / (R d))^2`` with ``R`` the distance to
   the next-nearest sample (capped at ``3 spacing``) -- continuous, exact at the samples.
3. **No leaks.** A neighbour counts only if its normal is within ``max_normal_angle`` of the
   texel's and the straight segment between the two surface points is unoccluded (one Embree ray
   per pair): a partition standing on a floor chart cuts the floor's interpolation. A texel left
   with no usable neighbour gets its own exact gather.
"""

from __future__ import annotations

import numpy as np

from .formfactor import point_triangle
from .links import CLUSTER_DEPTH, STRATA, _cluster_point_ff, _descendants

__all__ = ["gather", "gather_texels", "texel_spacing", "TEXEL_SPACING_FRACTION"]

_CORNERS = np.array([[i, j, l] for i in (0, 1) for j in (0, 1) for l in (0, 1)], float)


def _open(sol, pi, code):
    """Children of senders: clusters -> 2 nodes (leaf nodes -> their patch), elements -> 4."""
    tree, elem = sol.clusters, sol.elements
    out_p, out_c = [], []
    cl = code < 0
    if cl.any():
        node = -1 - code[cl]
        for kid in (tree.left[node], tree.right[node]):
            out_p.append(pi[cl])
            out_c.append(np.where(tree.left[kid] < 0, tree.patch[kid], -1 - kid))
    el = ~cl
    if el.any():
        e = code[el]
        out_p.append(np.repeat(pi[el], 4))
        out_c.append((elem.child[e][:, None] + np.arange(4)).reshape(-1))
    if not out_p:
        return pi[:0], code[:0]
    return np.concatenate(out_p), np.concatenate(out_c)


def _traverse(sol, x, n, pi, code, theta):
    """Barnes-Hut walk from (point, sender) pairs; returns accepted (point, sender) pairs."""
    tree, elem = sol.clusters, sol.elements
    acc_p, acc_c = [], []
    while len(pi):
        cl = code < 0
        keep = np.zeros(len(pi), bool)
        accept = np.zeros(len(pi), bool)
        if cl.any():
            ic = np.flatnonzero(cl)
            node = -1 - code[ic]
            lo, hi = tree.lo[node], tree.hi[node]
            cor = lo[:, None] + _CORNERS[None] * (hi - lo)[:, None]
            h = np.einsum("kvc,kc->kv", cor - x[pi[ic]][:, None], n[pi[ic]]).max(1)
            front = h > 0
            dist = np.linalg.norm(tree.center[node] - x[pi[ic]], axis=1)
            a = front & (tree.radius[node] < theta * dist) & (dist > tree.radius[node])
            keep[ic] = front
            accept[ic] = a
        if (~cl).any():
            ie = np.flatnonzero(~cl)
            e = code[ie]
            xp = x[pi[ie]]
            v = elem.verts[e]
            facing = np.einsum("kc,kc->k", elem.normal[e], xp - v[:, 0]) > 0
            above = np.einsum("kvc,kc->kv", v - xp[:, None], n[pi[ie]]).max(1) > 0
            dist = np.linalg.norm(elem.centroid[e] - xp, axis=1)
            leaf = elem.child[e] < 0
            a = leaf | (elem.radius[e] < theta * dist)
            keep[ie] = facing & above
            accept[ie] = a
        acc_p.append(pi[keep & accept])
        acc_c.append(code[keep & accept])
        op = keep & ~accept
        pi, code = _open(sol, pi[op], code[op])
    if not acc_p:
        return pi[:0], code[:0]
    return np.concatenate(acc_p), np.concatenate(acc_c)


def _form_factors(sol, x, n, pi, code):
    tree, elem = sol.clusters, sol.elements
    F = np.zeros(len(pi))
    el = code >= 0
    if el.any():
        F[el] = point_triangle(x[pi[el]], n[pi[el]], elem.verts[code[el]])
    if (~el).any():
        ic = np.flatnonzero(~el)
        desc = _descendants(tree, -1 - code[ic], CLUSTER_DEPTH)
        for j in range(desc.shape[1]):
            ok = np.flatnonzero(desc[:, j] >= 0)
            if len(ok):
                F[ic[ok]] += _cluster_point_ff(tree, desc[ok, j], x[pi[ic[ok]]], n[pi[ic[ok]]])
    return F


def _visibility(sol, x, n, pi, code, n_rays):
    tree, elem = sol.clusters, sol.elements
    k = len(pi)
    base = STRATA[n_rays]
    uv = np.broadcast_to(base[None], (k, n_rays, 2))
    q = np.zeros((k, n_rays, 3))
    nq = np.zeros((k, n_rays, 3))
    el = code >= 0
    if el.any():
        q[el] = elem.sample_points(code[el], uv[el])
        nq[el] = elem.normal[code[el]][:, None]
    if (~el).any():
        u = np.broadcast_to(((base[:, 0] * 0.618034 + base[:, 1]) % 1.0)[None], (int((~el).sum()), n_rays))
        qq, nn, _ = tree.sample(-1 - code[~el], u, uv[~el])
        q[~el] = qq
        nq[~el] = nn
    p = np.broadcast_to(x[pi][:, None], q.shape)
    npp = np.broadcast_to(n[pi][:, None], q.shape)
    d = q - p
    r2 = np.maximum(np.einsum("lsc,lsc->ls", d, d), 1e-300)
    w = (np.maximum(0.0, np.einsum("lsc,lsc->ls", npp, d))
         * np.maximum(0.0, -np.einsum("lsc,lsc->ls", nq, d)) / (r2 * r2))
    blocked = sol.occluders.occluded(p.reshape(-1, 3), q.reshape(-1, 3), npp.reshape(-1, 3),
                                     nq.reshape(-1, 3)).reshape(k, n_rays)
    ws = w.sum(1)
    return np.where(ws > 0, (w * ~blocked).sum(1) / np.where(ws > 0, ws, 1.0), (~blocked).mean(1))


def gather(sol, points: np.ndarray, normals: np.ndarray, theta: float = 0.3, n_rays: int = 8,
           vis_refine: int = 2, chunk: int = 1024) -> np.ndarray:
    """Indirect illuminance [lux] at ``points`` (k, 3) [m] with unit ``normals`` (k, 3).

    ``theta``: opening ratio; ``n_rays``: shadow rays per sender (1, 2, 4, 8 or 16);
    ``vis_refine``: how many times partly visible senders are opened and traced again.
    """
    x_all = np.asarray(points, float).reshape(-1, 3)
    n_all = np.asarray(normals, float).reshape(-1, 3)
    if len(x_all) != len(n_all):
        raise ValueError(f"gather: {len(x_all)} points but {len(n_all)} normals")
    if not (np.all(np.isfinite(x_all)) and np.all(np.isfinite(n_all))):
        raise ValueError("gather: points and normals must be finite")
    ln = np.linalg.norm(n_all, axis=1)
    if len(ln) and ln.min() <= 0:
        raise ValueError("gather: zero normal")
    n_all = n_all / ln[:, None]
    if n_rays not in STRATA:
        raise ValueError(f"gather: n_rays must be one of {sorted(STRATA)}")
    tree = sol.clusters
    root_code = tree.patch[0] if tree.left[0] < 0 else -1
    out = np.zeros(len(x_all))
    for s in range(0, len(x_all), chunk):
        x = x_all[s:s + chunk]
        n = n_all[s:s + chunk]
        pi = np.arange(len(x))
        code = np.full(len(x), root_code, np.int64)
        H = np.zeros(len(x))
        for rnd in range(vis_refine + 1):
            pi, code = _traverse(sol, x, n, pi, code, theta)
            if not len(pi):
                break
            F = _form_factors(sol, x, n, pi, code)
            live = F > 0
            pi, code, F = pi[live], code[live], F[live]
            vis = np.ones(len(pi))
            if sol.occluders is not None and len(pi):
                vis = _visibility(sol, x, n, pi, code, n_rays)
            B = np.where(code >= 0, sol.B_elem[np.maximum(code, 0)],
                         sol.B_node[np.maximum(-1 - code, 0)])
            openable = (code < 0) | (sol.elements.child[np.maximum(code, 0)] >= 0)
            redo = (vis > 0) & (vis < 1) & openable & (rnd < vis_refine)
            np.add.at(H, pi[~redo], (F * vis * B)[~redo])
            pi, code = _open(sol, pi[redo], code[redo])
        out[s:s + chunk] = H
    return out


#: Texel sample spacing per quality, as a fraction of the solver mesh's root-patch edge
#: (:attr:`SolverMesh.target_length`): indirect light is resolved by the hierarchy at about that
#: scale or finer where refinement asked for it.
TEXEL_SPACING_FRACTION = {"draft": 1 / 3, "default": 1 / 4, "high": 1 / 6}


def texel_spacing(sol, texel_size: float, quality: str = "default") -> int:
    """Sample lattice step [texels] for :func:`gather_texels`: ``fraction(quality) x root-patch
    edge / texel_size`` (``texel_size`` [m]), at least 1, at most 32."""
    if quality not in TEXEL_SPACING_FRACTION:
        raise ValueError(f"texel_spacing: unknown quality {quality!r}")
    if not (texel_size > 0):
        raise ValueError(f"texel_spacing: texel size must be > 0, got {texel_size!r}")
    edge = float(getattr(sol.mesh, "target_length", 0.0) or 0.0)
    k = TEXEL_SPACING_FRACTION[quality] * edge / float(texel_size)
    return int(np.clip(np.floor(k), 1, 32))


def _lattice(rows, cols, k):
    return (rows % k == 0) & (cols % k == 0)


def _group_coords(rows, cols, group, big):
    """(T, 3) texel coordinates with groups pushed ``big`` apart along a third axis."""
    return np.stack([cols.astype(float), rows.astype(float), group.astype(float) * big], 1)


def _pick_samples(rows, cols, group, spacing, big):
    """Bool (T,): the sample texels (module doc, step 1)."""
    from scipy.spatial import cKDTree

    xyz = _group_coords(rows, cols, group, big)
    sample = _lattice(rows, cols, spacing)
    k = spacing
    while k > 1:
        k = max(1, k // 2)
        cand = np.flatnonzero(_lattice(rows, cols, k) & ~sample)
        if not len(cand):
            continue
        if sample.any():
            d, _ = cKDTree(xyz[sample]).query(xyz[cand], k=1, distance_upper_bound=spacing + 1e-9)
            cand = cand[~np.isfinite(d)]
        # among the uncovered candidates keep a spacing-apart subset (greedy, in index order)
        while len(cand):
            sample[cand] = True
            # drop the candidates that became redundant: a candidate is redundant when another
            # candidate of the same group lies within ``spacing`` and has a smaller index
            tree = cKDTree(xyz[cand])
            pairs = tree.query_pairs(spacing + 1e-9, output_type="ndarray")
            if not len(pairs):
                break
            lose = np.zeros(len(cand), bool)
            lose[pairs.max(1)] = True
            # keep the first of each pair, re-test the dropped ones against the kept ones
            drop = cand[lose]
            sample[drop] = False
            d, _ = cKDTree(xyz[sample]).query(xyz[drop], k=1, distance_upper_bound=spacing + 1e-9)
            cand = drop[~np.isfinite(d)]
    return sample


def gather_texels(sol, points: np.ndarray, normals: np.ndarray, rows: np.ndarray,
                  cols: np.ndarray, group: np.ndarray, spacing: int = 8, neighbours: int = 4,
                  max_normal_angle: float = 30.0, info: dict | None = None,
                  **gather_kw) -> np.ndarray:
    """Indirect illuminance [lux] at lightmap texels by sparse gather + interpolation (module doc).

    Parameters
    ----------
    sol : the :class:`~radiosity.hr.solver.RadiositySolution`.
    points (T, 3) [m], normals (T, 3) unit: each texel's surface point and the normal it faces.
    rows, cols (T,) int: the texel's image coordinates; group (T,) int: its interpolation group
        (the lightmap chart); values are interpolated only between texels of one group.
    spacing : sample lattice step [texels] (1 = exact gather at every texel).
    neighbours : samples per texel in the Shepard interpolation.
    max_normal_angle : [deg] neighbours whose normal differs more are not used.
    info : optional dict receiving ``samples``, ``orphans`` (texels gathered exactly because no
        neighbour was usable) and ``rays`` (interpolation visibility rays).
    gather_kw : passed to :func:`gather` for the samples (default ``n_rays=4``).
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
    gather_kw.setdefault("n_rays", 4)
    stats = {"samples": T, "orphans": 0, "rays": 0}
    if T == 0 or spacing == 1:
        out = gather(sol, x, n, **gather_kw) if T else np.zeros(0)
        if info is not None:
            info.update(stats)
        return out
    ln = np.linalg.norm(n, axis=1)
    if ln.min() <= 0 or not np.all(np.isfinite(ln)):
        raise ValueError("gather_texels: zero or non-finite normal")
    n = n / ln[:, None]

    big = 8.0 * (float(max(np.ptp(rows), np.ptp(cols))) + 4.0 * spacing + 1.0)
    sample = _pick_samples(rows, cols, group, spacing, big)
    sid = np.flatnonzero(sample)
    out = np.zeros(T)
    out[sid] = gather(sol, x[sid], n[sid], **gather_kw)

    other = np.flatnonzero(~sample)
    if len(other):
        xyz = _group_coords(rows, cols, group, big)
        kq = min(neighbours + 1, len(sid))
        d, j = cKDTree(xyz[sid]).query(xyz[other], k=kq)
        d = d.reshape(len(other), kq)
        j = j.reshape(len(other), kq)
        cap = 3.0 * spacing
        if kq > neighbours:
            R = np.minimum(d[:, -1], cap)
            d, j = d[:, :-1], j[:, :-1]
        else:
            R = np.full(len(other), cap)
        s = sid[j]                                                  # (m, K) sample texels
        d = np.maximum(d, 1e-12)
        w = (np.maximum(R[:, None] - d, 0.0) / (R[:, None] * d)) ** 2
        cos_max = np.cos(np.radians(max_normal_angle))
        w[np.einsum("mc,mkc->mk", n[other], n[s]) < cos_max] = 0.0
        w[group[s] != group[other][:, None]] = 0.0
        live = w > 0
        if sol.occluders is not None and live.any():
            ti, kj = np.nonzero(live)
            a, b = other[ti], s[ti, kj]
            # both ends lifted off their (common) surface by the same small height, so the
            # segment runs parallel to it: only geometry standing on the surface blocks it
            h = 16.0 * float(getattr(sol.occluders, "epsilon", 0.0))
            blocked = sol.occluders.occluded(x[a] + h * n[a], x[b] + h * n[b], n[a], n[b])
            stats["rays"] = int(len(a))
            w[ti[blocked], kj[blocked]] = 0.0
        ws = w.sum(1)
        ok = ws > 0
        out[other[ok]] = (w[ok] * out[s[ok]]).sum(1) / ws[ok]
        orphan = other[~ok]
        if len(orphan):
            out[orphan] = gather(sol, x[orphan], n[orphan], **gather_kw)
        stats["orphans"] = int(len(orphan))
    stats["samples"] = int(len(sid))
    if info is not None:
        info.update(stats)
    return out
