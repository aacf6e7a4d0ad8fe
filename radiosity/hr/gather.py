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
"""

from __future__ import annotations

import numpy as np

from .formfactor import point_triangle
from .links import CLUSTER_DEPTH, STRATA, _cluster_point_ff, _descendants

__all__ = ["gather"]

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
