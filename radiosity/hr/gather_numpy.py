"""The final gather's inner loops in numpy, for small gathers (a few hundred sensors).

The same functions, signatures and maths as :mod:`radiosity.hr.gather_kernels` (numba), as
level-by-level array passes instead of one compiled loop per (point, sender) pair: ~10 us per
pair against a few hundred nanoseconds, but no compiler to load. numba's import and its first
cached call cost ~1.2 s of CPU (and ~120 MB resident), more than a sensor grid's whole gather
takes here; :func:`radiosity.hr.gather.kernels_for` picks one or the other by the number of
points. Sums run in another order than the compiled ones, so results agree to rounding
(~1e-15 relative), not bit for bit; accepted pairs come level by level, not depth first.
"""

from __future__ import annotations

import numpy as np

from .formfactor import point_triangle

__all__ = ["sender_sums", "visibility_segments", "traverse_pairs", "three_point_rows",
           "clear_rows"]


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def three_point_rows(g, x, n, B=None):
    """Degree-2 rule on packed element rows ``g`` (k, 17) seen from ``x``, ``n`` (k, 3), the
    rule's points weighted by ``B`` (k, 3) (:func:`radiosity.hr.gather._three_point`)."""
    v0, v1, v2, m = g[:, 0:3], g[:, 3:6], g[:, 6:9], g[:, 9:12]
    c = (v0 + v1 + v2) / 6.0 - x
    out = np.zeros(len(g))
    for q, vq in enumerate((v0, v1, v2)):
        d = c + 0.5 * vq                                        # the rule's q-th point - x
        r2 = _dot(d, d)
        k = np.maximum(0.0, _dot(d, n)) * np.maximum(0.0, -_dot(d, m)) / (r2 * r2)
        out += k if B is None else k * B[:, q]
    return out * g[:, 16] / (3.0 * np.pi)


def clear_rows(g, x, n):
    """Lambert's contour integral of packed rows ``g`` (k, 17) wholly above the tangent plane
    of ``x``, ``n`` (k, 3) and facing it (:func:`radiosity.hr.gather._point_triangle_clear`)."""
    u = []
    for j in range(3):
        r = g[:, 3 * j:3 * j + 3] - x
        u.append(r / np.sqrt(_dot(r, r))[:, None])
    total = np.zeros(len(g))
    for a, b in ((0, 1), (1, 2), (2, 0)):
        c = np.cross(u[a], u[b])
        sn = np.sqrt(_dot(c, c))
        total += np.arctan2(sn, _dot(u[a], u[b])) * _dot(n, c) / np.maximum(sn, 1e-300)
    return np.minimum(np.abs(total) / (2.0 * np.pi), 1.0)


def traverse_pairs(x, n, pi, code, NP, EP, left, right, patch, child, theta):
    """Barnes-Hut walk from (point, sender) pairs: the accepted (point, sender code) pairs
    (:func:`radiosity.hr.gather_kernels.traverse_pairs`, level by level)."""
    acc_p, acc_c = [pi[:0]], [code[:0]]
    while len(pi):
        keep = np.zeros(len(pi), bool)
        accept = np.zeros(len(pi), bool)
        ic = np.flatnonzero(code < 0)
        if len(ic):
            g, xp, nq = NP[-1 - code[ic]], x[pi[ic]], n[pi[ic]]
            d = g[:, 0:3] - xp
            h = _dot(d, nq) + _dot(g[:, 3:6], np.abs(nq))
            dist = np.sqrt(_dot(d, d))
            keep[ic] = h > 0                                    # box not wholly behind
            accept[ic] = (g[:, 9] < theta * dist) & (dist > g[:, 9])
        ie = np.flatnonzero(code >= 0)
        if len(ie):
            e = code[ie]
            g, xp, nq = EP[e], x[pi[ie]], n[pi[ie]]
            xn = _dot(xp, nq)
            above = np.max([_dot(g[:, 3 * j:3 * j + 3], nq) for j in range(3)], axis=0) > xn
            keep[ie] = (_dot(g[:, 9:12], xp - g[:, 0:3]) > 0) & above
            d = g[:, 12:15] - xp
            accept[ie] = (child[e] < 0) | (g[:, 15] < theta * np.sqrt(_dot(d, d)))
        acc_p.append(pi[keep & accept])
        acc_c.append(code[keep & accept])
        op = keep & ~accept
        pi, code = _open(pi[op], code[op], left, right, patch, child)
    return np.concatenate(acc_p), np.concatenate(acc_c)


def _open(pi, code, left, right, patch, child):
    """Children of senders: clusters -> 2 nodes (leaf nodes -> their patch), elements -> 4."""
    cl = code < 0
    node = -1 - code[cl]
    out_p, out_c = [], []
    for kid in (left[node], right[node]):
        out_p.append(pi[cl])
        out_c.append(np.where(left[kid] < 0, patch[kid], -1 - kid))
    e = code[~cl]
    out_p.append(np.repeat(pi[~cl], 4))
    out_c.append((child[e][:, None] + np.arange(4)).reshape(-1))
    return np.concatenate(out_p), np.concatenate(out_c)


def sender_sums(x, n, pi, code, NP, EP, bins, nnz, left, right, patch, child, B, weighted,
                ff_theta, rule_ratio):
    """Per pair: the unoccluded form factor (``weighted`` False) or irradiance per unit
    visibility [lux] (True) of sender ``code[k]`` seen from ``x[pi[k]]`` facing ``n[pi[k]]``
    (:func:`radiosity.hr.gather_kernels.sender_sums`)."""
    out = np.zeros(len(code))
    own = np.arange(len(code))
    cur = np.asarray(code, np.int64)
    p = np.asarray(pi, np.int64)
    while len(cur):
        nxt_c, nxt_p, nxt_o = [], [], []
        ic = np.flatnonzero(cur < 0)
        if len(ic):
            node, pc, oc = -1 - cur[ic], p[ic], own[ic]
            g, xp, nq = NP[node], x[pc], n[pc]
            sc = _dot(g[:, 0:3], nq) - _dot(xp, nq)
            ex = _dot(g[:, 3:6], np.abs(nq))
            front = sc + ex > 0
            d = g[:, 6:9] - xp
            r2 = _dot(d, d)
            dist = np.sqrt(r2)
            leaf = left[node] < 0
            small = g[:, 9] < np.where(sc - ex < 0, 0.5 * ff_theta, ff_theta) * dist
            pt = np.flatnonzero(front & small & ~leaf)         # one point per small node
            if len(pt):
                w = d[pt] / dist[pt, None]
                cr = np.maximum(0.0, _dot(nq[pt], w))
                nb = node[pt]
                kb = int(nnz[nb].max())
                P = np.maximum(0.0, np.einsum("kbc,kc->kb", bins[nb, :kb], -w)).sum(1)
                out += np.bincount(oc[pt], cr * P / (np.pi * r2[pt]), len(out))
            lf = np.flatnonzero(front & leaf)                  # tree leaves: their patch
            nxt_c.append(patch[node[lf]])
            nxt_p.append(pc[lf])
            nxt_o.append(oc[lf])
            op = np.flatnonzero(front & ~leaf & ~small)
            for kid in (left, right):
                nxt_c.append(-1 - kid[node[op]])
                nxt_p.append(pc[op])
                nxt_o.append(oc[op])
        ie = np.flatnonzero(cur >= 0)
        if len(ie):
            e, pe, oe = cur[ie], p[ie], own[ie]
            g, xp, nq = EP[e], x[pe], n[pe]
            xn = _dot(xp, nq)
            h = [_dot(g[:, 3 * j:3 * j + 3], nq) - xn for j in range(3)]
            live = (_dot(g[:, 9:12], xp - g[:, 0:3]) > 0) & (np.maximum(np.maximum(*h[:2]),
                                                                         h[2]) > 0)
            clear = live & (np.minimum(np.minimum(*h[:2]), h[2]) > 0)  # wholly above
            dc = g[:, 12:15] - xp
            rd2 = g[:, 15] ** 2 / _dot(dc, dc)                  # (radius / distance)^2
            leaf = child[e] < 0
            op = e[:0]
            done = np.ones(len(e), bool)
            if weighted:
                rule = clear & (rd2 < rule_ratio ** 2)
                ch = np.flatnonzero(~leaf & rule)
                op = np.flatnonzero(~leaf & live & ~rule)
                if len(ch):
                    # corner children's exitances, shifted to keep the element's mean
                    Bq = B[child[e[ch]][:, None] + np.arange(3)]
                    Bq = Bq + (B[e[ch]] - Bq.mean(1))[:, None]
                    out += np.bincount(oe[ch], three_point_rows(g[ch], xp[ch], nq[ch], Bq),
                                       len(out))
                done = leaf
            near = rd2 >= ff_theta ** 2
            # small and clear: the rule; near and clear: the exact integral; straddling: clipped
            for kind, sel in ((0, done & clear & ~near), (1, done & clear & near),
                              (2, done & live & ~clear)):
                idx = np.flatnonzero(sel)
                if not len(idx):
                    continue
                if kind == 0:
                    fe = three_point_rows(g[idx], xp[idx], nq[idx])
                elif kind == 1:
                    fe = clear_rows(g[idx], xp[idx], nq[idx])
                else:
                    fe = point_triangle(xp[idx], nq[idx], g[idx, :9].reshape(-1, 3, 3))
                out += np.bincount(oe[idx], fe * B[e[idx]] if weighted else fe, len(out))
            if len(op):
                nxt_c.append((child[e[op]][:, None] + np.arange(4)).reshape(-1))
                nxt_p.append(np.repeat(pe[op], 4))
                nxt_o.append(np.repeat(oe[op], 4))
        if not nxt_c:
            break
        cur = np.concatenate(nxt_c)
        p = np.concatenate(nxt_p)
        own = np.concatenate(nxt_o)
    return out


def visibility_segments(x, n, pi, inv, Q, NQ, BQ, L):
    """Shadow segments of (point, sender) pairs
    (:func:`radiosity.hr.gather_kernels.visibility_segments`): weights ``w`` (k, s), which
    segments to trace (k, s) and, for those in row-major order, origins, lifted targets, origin
    and target normals (m, 3)."""
    q, nq = Q[inv], NQ[inv]
    xp, npp = x[pi], n[pi]
    d = q - xp[:, None]
    r2 = np.maximum(np.einsum("lsc,lsc->ls", d, d), 1e-300)
    w = (np.maximum(0.0, np.einsum("lc,lsc->ls", npp, d))
         * np.maximum(0.0, -np.einsum("lsc,lsc->ls", nq, d)) / (r2 * r2)) * BQ[inv]
    trace = (w > 0) | ~(w.sum(1) > 0)[:, None]
    li, si = np.nonzero(trace)
    T = q[li, si] + L[inv][li, si][:, None] * nq[li, si]
    return w, trace, xp[li], T, npp[li], nq[li, si]
