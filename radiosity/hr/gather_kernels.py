"""Compiled inner loops of the final gather (numba): the per-(point, sender) light sum.

:func:`sender_sums` is :func:`radiosity.hr.gather._sender_sum`'s walk -- each accepted sender
opened down to parts of ``radius < FF_THETA * distance`` -- as one loop per pair with its own
small stack instead of arrays of (pair, part) rows re-indexed every level: the numpy form
spends ~10 us per pair on temporaries and fancy indexing, this one a few hundred nanoseconds.
Pairs run in parallel (``prange``); each pair's parts are summed by one thread in a fixed
order, so the result does not depend on the number of threads. The maths is the numpy form's,
term by term (packed rows of :class:`~radiosity.hr.gather.SenderTables`); sums run in another
order, so results agree to rounding (~1e-15 relative), not bit for bit.

:func:`visibility_segments` builds the shadow segments of (point, sender) pairs for Embree in
one pass. Compiled on first use and cached on disk next to this file (``cache=True``). Threads
wait passively (``OMP_WAIT_POLICY``, unless the user set it): on a shared machine spinning
threads burn the CPU other processes need.
"""

from __future__ import annotations

import math

import numpy as np

from .. import compiled  # noqa: F401  (numba's environment, before numba is imported)
from numba import njit, prange  # noqa: E402

__all__ = ["sender_sums", "visibility_segments", "traverse_pairs", "three_point_rows", "clear_rows",
           "point_triangle_rows"]

_INV_2PI = 1.0 / (2.0 * math.pi)


@njit(cache=True, inline="always")
def _arc(nx, ny, nz, px, py, pz, qx, qy, qz):
    """``angle(p, q) * n . (p x q) / |p x q|`` of unit vectors (0 where ``p x q`` vanishes)."""
    cx = py * qz - pz * qy
    cy = pz * qx - px * qz
    cz = px * qy - py * qx
    sn = math.sqrt(cx * cx + cy * cy + cz * cz)
    if not sn > 1e-300:
        return 0.0
    return math.atan2(sn, px * qx + py * qy + pz * qz) * (nx * cx + ny * cy + nz * cz) / sn


@njit(cache=True)
def _clipped(g, x, n, w):
    """Exact point-to-triangle form factor with horizon clipping (packed element row ``g``):
    :func:`radiosity.hr.formfactor.point_triangle` for one triangle; ``w`` (6, 3) scratch."""
    rel = w[0:3]
    for v in range(3):
        for c in range(3):
            rel[v, c] = g[3 * v + c] - x[c]
    e1x, e1y, e1z = rel[1, 0] - rel[0, 0], rel[1, 1] - rel[0, 1], rel[1, 2] - rel[0, 2]
    e2x, e2y, e2z = rel[2, 0] - rel[0, 0], rel[2, 1] - rel[0, 1], rel[2, 2] - rel[0, 2]
    nsx = e1y * e2z - e1z * e2y
    nsy = e1z * e2x - e1x * e2z
    nsz = e1x * e2y - e1y * e2x
    if not (-(nsx * rel[0, 0] + nsy * rel[0, 1] + nsz * rel[0, 2]) > 0):
        return 0.0
    return _horizon(rel, n, w)


@njit(cache=True, inline="always")
def _horizon(rel, n, w):
    """The contour integral of a sender facing the receiver, vertices ``rel`` (3, 3) relative to
    it, clipped to its upper half-space; ``w[3:6]`` scratch."""
    scale = 0.0
    for v in range(3):
        for c in range(3):
            scale = max(scale, abs(rel[v, c]))
    scale += 1e-300
    u = w[3:6]
    d0 = rel[0, 0] * n[0] + rel[0, 1] * n[1] + rel[0, 2] * n[2]
    d1 = rel[1, 0] * n[0] + rel[1, 1] * n[1] + rel[1, 2] * n[2]
    d2 = rel[2, 0] * n[0] + rel[2, 1] * n[1] + rel[2, 2] * n[2]
    lim = 1e-12 * scale
    a0, a1, a2 = d0 > lim, d1 > lim, d2 > lim
    if not (a0 or a1 or a2):
        return 0.0
    for v in range(3):
        ln = math.sqrt(rel[v, 0] ** 2 + rel[v, 1] ** 2 + rel[v, 2] ** 2)
        if not ln > 0:
            ln = 1.0
        for c in range(3):
            u[v, c] = rel[v, c] / ln
    total = 0.0
    exx = exy = exz = enx = eny = enz = 0.0
    crossing = False
    for e in range(3):
        a, b = e, (e + 1) % 3
        aa = a0 if a == 0 else (a1 if a == 1 else a2)
        ab = a0 if b == 0 else (a1 if b == 1 else a2)
        if not (aa or ab):
            continue
        ix = iy = iz = 0.0
        if aa != ab:
            da = d0 if a == 0 else (d1 if a == 1 else d2)
            db = d0 if b == 0 else (d1 if b == 1 else d2)
            t = da / (da - db)
            ix = rel[a, 0] + t * (rel[b, 0] - rel[a, 0])
            iy = rel[a, 1] + t * (rel[b, 1] - rel[a, 1])
            iz = rel[a, 2] + t * (rel[b, 2] - rel[a, 2])
            il = math.sqrt(ix * ix + iy * iy + iz * iz)
            if not il > 0:
                il = 1.0
            ix, iy, iz = ix / il, iy / il, iz / il
            crossing = True
            if aa:
                exx, exy, exz = ix, iy, iz
            else:
                enx, eny, enz = ix, iy, iz
        sx, sy, sz = (u[a, 0], u[a, 1], u[a, 2]) if aa else (ix, iy, iz)
        fx, fy, fz = (u[b, 0], u[b, 1], u[b, 2]) if ab else (ix, iy, iz)
        total += _arc(n[0], n[1], n[2], sx, sy, sz, fx, fy, fz)
    if crossing:
        total += _arc(n[0], n[1], n[2], exx, exy, exz, enx, eny, enz)
    return min(abs(total) * _INV_2PI, 1.0)


@njit(cache=True, parallel=True)
def point_triangle_rows(x, n, tri):
    """:func:`radiosity.hr.formfactor.point_triangle` compiled: row ``i`` of ``x`` (k, 3),
    ``n`` (k, 3) against triangle ``tri[i]`` (k, 3, 3), the same maths and the same front test
    (``(v1 - v0) x (v2 - v0) . (x - v0) > 0``) term by term: results agree to rounding (~1e-14),
    except for a point in the sender's own plane, whose front test rounding decides."""
    k = len(x)
    out = np.zeros(k)
    for s in prange((k + BLOCK - 1) // BLOCK):
        w = np.empty((6, 3))
        for i in range(s * BLOCK, min(k, (s + 1) * BLOCK)):
            t = tri[i]
            e1x, e1y, e1z = t[1, 0] - t[0, 0], t[1, 1] - t[0, 1], t[1, 2] - t[0, 2]
            e2x, e2y, e2z = t[2, 0] - t[0, 0], t[2, 1] - t[0, 1], t[2, 2] - t[0, 2]
            front = ((e1y * e2z - e1z * e2y) * (x[i, 0] - t[0, 0])
                     + (e1z * e2x - e1x * e2z) * (x[i, 1] - t[0, 1])
                     + (e1x * e2y - e1y * e2x) * (x[i, 2] - t[0, 2]))
            if not front > 0:
                continue
            rel = w[0:3]
            for v in range(3):
                for c in range(3):
                    rel[v, c] = t[v, c] - x[i, c]
            out[i] = _horizon(rel, n[i], w)
    return out


@njit(cache=True)
def _clear(g, x, n, w):
    """Lambert's contour integral for a triangle wholly above the tangent plane, facing it
    (``w`` (6, 3) scratch)."""
    u = w[3:6]
    for v in range(3):
        rx, ry, rz = g[3 * v] - x[0], g[3 * v + 1] - x[1], g[3 * v + 2] - x[2]
        ln = math.sqrt(rx * rx + ry * ry + rz * rz)
        u[v, 0], u[v, 1], u[v, 2] = rx / ln, ry / ln, rz / ln
    total = 0.0
    for a in range(3):
        b = (a + 1) % 3
        cx = u[a, 1] * u[b, 2] - u[a, 2] * u[b, 1]
        cy = u[a, 2] * u[b, 0] - u[a, 0] * u[b, 2]
        cz = u[a, 0] * u[b, 1] - u[a, 1] * u[b, 0]
        sn = math.sqrt(cx * cx + cy * cy + cz * cz)
        dt = u[a, 0] * u[b, 0] + u[a, 1] * u[b, 1] + u[a, 2] * u[b, 2]
        total += math.atan2(sn, dt) * (n[0] * cx + n[1] * cy + n[2] * cz) / max(sn, 1e-300)
    return min(abs(total) * _INV_2PI, 1.0)


@njit(cache=True)
def _three_point(g, x, n, b0, b1, b2):
    """Degree-2 rule on the sender (three points, the corner children's centroids), point ``q``
    weighted by ``b_q``: :func:`radiosity.hr.gather._three_point` for one element."""
    cx = (g[0] + g[3] + g[6]) / 6.0 - x[0]
    cy = (g[1] + g[4] + g[7]) / 6.0 - x[1]
    cz = (g[2] + g[5] + g[8]) / 6.0 - x[2]
    out = 0.0
    for q in range(3):
        dx = cx + 0.5 * g[3 * q]
        dy = cy + 0.5 * g[3 * q + 1]
        dz = cz + 0.5 * g[3 * q + 2]
        r2 = dx * dx + dy * dy + dz * dz
        k = (max(0.0, dx * n[0] + dy * n[1] + dz * n[2])
             * max(0.0, -(dx * g[9] + dy * g[10] + dz * g[11])) / (r2 * r2))
        out += k * (b0 if q == 0 else (b1 if q == 1 else b2))
    return out * g[16] / (3.0 * math.pi)


#: Pairs per parallel task of :func:`sender_sums` (each task owns one stack and scratch).
BLOCK = 64


@njit(cache=True, parallel=True)
def sender_sums(x, n, pi, code, NP, EP, bins, nnz, left, right, patch, child, B, weighted,
                ff_theta, rule_ratio):
    """Per pair ``k``: the unoccluded form factor (``weighted`` False) or irradiance per unit
    visibility [lux] (True) of sender ``code[k]`` seen from point ``x[pi[k]]`` facing
    ``n[pi[k]]`` (:func:`radiosity.hr.gather._sender_sum`)."""
    K = len(pi)
    out = np.zeros(K)
    for blk in prange((K + BLOCK - 1) // BLOCK):
        stack = np.empty(256, np.int64)
        w = np.empty((6, 3))
        for k in range(blk * BLOCK, min(K, (blk + 1) * BLOCK)):
            out[k], stack = _sender_sum1(x[pi[k]], n[pi[k]], code[k], NP, EP, bins, nnz, left,
                                         right, patch, child, B, weighted, ff_theta,
                                         rule_ratio, stack, w)
    return out


@njit(cache=True)
def _sender_sum1(xp, nq, code, NP, EP, bins, nnz, left, right, patch, child, B, weighted,
                 ff_theta, rule_ratio, stack, w):
    """One pair of :func:`sender_sums`; returns (its sum, the stack, grown if it had to)."""
    rr2 = rule_ratio * rule_ratio
    ff2 = ff_theta * ff_theta
    xn = xp[0] * nq[0] + xp[1] * nq[1] + xp[2] * nq[2]
    stack[0] = code
    top = 1
    acc = 0.0
    while top > 0:
        top -= 1
        c = stack[top]
        if top + 4 >= len(stack):                           # deep quadtrees: grow the stack
            bigger = np.empty(2 * len(stack), np.int64)
            bigger[:top + 1] = stack[:top + 1]
            stack = bigger
        if c < 0:
            node = -1 - c
            sc = NP[node, 0] * nq[0] + NP[node, 1] * nq[1] + NP[node, 2] * nq[2] - xn
            ex = (NP[node, 3] * abs(nq[0]) + NP[node, 4] * abs(nq[1])
                  + NP[node, 5] * abs(nq[2]))
            if not (sc + ex > 0):
                continue
            if left[node] < 0:
                stack[top] = patch[node]
                top += 1
                continue
            dx, dy, dz = NP[node, 6] - xp[0], NP[node, 7] - xp[1], NP[node, 8] - xp[2]
            r2 = dx * dx + dy * dy + dz * dz
            dist = math.sqrt(r2)
            lim = 0.5 * ff_theta if sc - ex < 0 else ff_theta  # straddling: half
            if NP[node, 9] < lim * dist:
                wx, wy, wz = dx / dist, dy / dist, dz / dist
                cr = max(0.0, nq[0] * wx + nq[1] * wy + nq[2] * wz)
                P = 0.0
                for b in range(nnz[node]):
                    P += max(0.0, -(bins[node, b, 0] * wx + bins[node, b, 1] * wy
                                    + bins[node, b, 2] * wz))
                acc += cr * P / (math.pi * r2)
            else:
                stack[top] = -1 - left[node]
                stack[top + 1] = -1 - right[node]
                top += 2
            continue
        e = c
        g = EP[e]
        h0 = g[0] * nq[0] + g[1] * nq[1] + g[2] * nq[2] - xn
        h1 = g[3] * nq[0] + g[4] * nq[1] + g[5] * nq[2] - xn
        h2 = g[6] * nq[0] + g[7] * nq[1] + g[8] * nq[2] - xn
        facing = g[9] * (xp[0] - g[0]) + g[10] * (xp[1] - g[1]) + g[11] * (xp[2] - g[2])
        live = facing > 0 and max(max(h0, h1), h2) > 0
        clear = min(min(h0, h1), h2) > 0
        dx, dy, dz = g[12] - xp[0], g[13] - xp[1], g[14] - xp[2]
        rd2 = g[15] ** 2 / (dx * dx + dy * dy + dz * dz)
        be = B[e] if weighted else 1.0
        c0 = child[e]
        if weighted and c0 >= 0:
            if clear and rd2 < rr2:
                # corner children's exitances shifted to keep the element's mean
                s = B[e] - (B[c0] + B[c0 + 1] + B[c0 + 2]) / 3.0
                acc += _three_point(g, xp, nq, B[c0] + s, B[c0 + 1] + s, B[c0 + 2] + s)
            elif live:
                for j in range(4):
                    stack[top + j] = c0 + 3 - j
                top += 4
            continue
        if not live:
            continue
        if clear and rd2 < ff2:
            acc += _three_point(g, xp, nq, 1.0, 1.0, 1.0) * be
        elif clear:
            acc += _clear(g, xp, nq, w) * be
        else:
            acc += _clipped(g, xp, nq, w) * be
    return acc, stack


@njit(cache=True)
def three_point_rows(g, x, n, B):
    """:func:`_three_point` of packed rows ``g`` (k, 17) seen from ``x``, ``n`` (k, 3), the
    rule's points weighted by ``B`` (k, 3)."""
    out = np.empty(len(g))
    for k in range(len(g)):
        out[k] = _three_point(g[k], x[k], n[k], B[k, 0], B[k, 1], B[k, 2])
    return out


@njit(cache=True)
def clear_rows(g, x, n):
    """:func:`_clear` of packed rows ``g`` (k, 17) seen from ``x``, ``n`` (k, 3)."""
    out = np.empty(len(g))
    w = np.empty((6, 3))
    for k in range(len(g)):
        out[k] = _clear(g[k], x[k], n[k], w)
    return out


@njit(cache=True, parallel=True)
def visibility_segments(x, n, pi, inv, Q, NQ, BQ, L):
    """Shadow segments of (point, sender) pairs (:func:`radiosity.hr.gather.visibility`).

    Pair ``k`` is point ``pi[k]`` and the sample pattern ``inv[k]`` of its sender: points
    ``Q`` (u, s, 3), normals ``NQ``, exitance weights ``BQ`` (u, s) and the heights
    ``L`` (u, s) [m] by which each sample point is lifted along its normal for the segment
    (:func:`radiosity.hr.deviation.input_ahead`). Returns the weights ``w`` (k, s), ``B cos cos / r^2``
    of the unlifted points, which segments to trace (k, s: weight > 0, or every one of a pair of
    zero weight) and, for those in row-major order, origins, (lifted) targets, origin and target
    normals (m, 3)."""
    K, S = len(pi), Q.shape[1]
    w = np.zeros((K, S))
    trace = np.zeros((K, S), np.bool_)
    count = np.zeros(K, np.int64)
    for k in prange(K):
        p, u = pi[k], inv[k]
        tot = 0.0
        for j in range(S):
            dx, dy, dz = Q[u, j, 0] - x[p, 0], Q[u, j, 1] - x[p, 1], Q[u, j, 2] - x[p, 2]
            r2 = max(dx * dx + dy * dy + dz * dz, 1e-300)
            wj = (max(0.0, n[p, 0] * dx + n[p, 1] * dy + n[p, 2] * dz)
                  * max(0.0, -(NQ[u, j, 0] * dx + NQ[u, j, 1] * dy + NQ[u, j, 2] * dz))
                  / (r2 * r2)) * BQ[u, j]
            w[k, j] = wj
            tot += wj
        c = 0
        for j in range(S):
            t = w[k, j] > 0 or not tot > 0
            trace[k, j] = t
            c += t
        count[k] = c
    start = np.zeros(K + 1, np.int64)
    for k in range(K):
        start[k + 1] = start[k] + count[k]
    m = start[K]
    O = np.empty((m, 3))
    T = np.empty((m, 3))
    NO = np.empty((m, 3))
    NT = np.empty((m, 3))
    for k in prange(K):
        p, u = pi[k], inv[k]
        i = start[k]
        for j in range(S):
            if not trace[k, j]:
                continue
            for c in range(3):
                O[i, c] = x[p, c]
                NO[i, c] = n[p, c]
                NT[i, c] = NQ[u, j, c]
                T[i, c] = Q[u, j, c] + L[u, j] * NQ[u, j, c]
            i += 1
    return w, trace, O, T, NO, NT


@njit(cache=True)
def _walk(xp, nq, code, NP, EP, left, right, patch, child, theta, out, at, stack):
    """Barnes-Hut walk from one (point, sender) pair (:func:`traverse_pairs`): the accepted
    sender codes are written to ``out[at:]`` (when ``out`` is not empty); returns (how many,
    the stack, grown if it had to)."""
    xn = xp[0] * nq[0] + xp[1] * nq[1] + xp[2] * nq[2]
    stack[0] = code
    top = 1
    m = 0
    write = len(out) > 0
    while top > 0:
        top -= 1
        c = stack[top]
        if top + 4 >= len(stack):
            bigger = np.empty(2 * len(stack), np.int64)
            bigger[:top + 1] = stack[:top + 1]
            stack = bigger
        if c < 0:
            node = -1 - c
            dx, dy, dz = NP[node, 0] - xp[0], NP[node, 1] - xp[1], NP[node, 2] - xp[2]
            h = (dx * nq[0] + dy * nq[1] + dz * nq[2]
                 + NP[node, 3] * abs(nq[0]) + NP[node, 4] * abs(nq[1]) + NP[node, 5] * abs(nq[2]))
            if not h > 0:                                   # box wholly behind the plane
                continue
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            r = NP[node, 9]
            if r < theta * dist and dist > r:
                if write:
                    out[at + m] = c
                m += 1
                continue
            for kid in (left[node], right[node]):
                stack[top] = patch[kid] if left[kid] < 0 else -1 - kid
                top += 1
            continue
        g = EP[c]
        facing = g[9] * (xp[0] - g[0]) + g[10] * (xp[1] - g[1]) + g[11] * (xp[2] - g[2])
        h0 = g[0] * nq[0] + g[1] * nq[1] + g[2] * nq[2] - xn
        h1 = g[3] * nq[0] + g[4] * nq[1] + g[5] * nq[2] - xn
        h2 = g[6] * nq[0] + g[7] * nq[1] + g[8] * nq[2] - xn
        if not (facing > 0 and max(max(h0, h1), h2) > 0):
            continue
        dx, dy, dz = g[12] - xp[0], g[13] - xp[1], g[14] - xp[2]
        c0 = child[c]
        if c0 < 0 or g[15] < theta * math.sqrt(dx * dx + dy * dy + dz * dz):
            if write:
                out[at + m] = c
            m += 1
            continue
        for j in range(4):
            stack[top + j] = c0 + 3 - j
        top += 4
    return m, stack


@njit(cache=True, parallel=True)
def traverse_pairs(x, n, pi, code, NP, EP, left, right, patch, child, theta):
    """Barnes-Hut walk from (point, sender) pairs (:func:`radiosity.hr.gather.traverse`):
    returns the accepted (point (A,), sender code (A,)) pairs, each input pair's in a fixed
    depth-first order. Two passes (count, then fill), parallel over the input pairs."""
    K = len(pi)
    cnt = np.zeros(K, np.int64)
    nblk = (K + BLOCK - 1) // BLOCK
    none = np.empty(0, np.int64)
    for blk in prange(nblk):
        stack = np.empty(256, np.int64)
        for k in range(blk * BLOCK, min(K, (blk + 1) * BLOCK)):
            cnt[k], stack = _walk(x[pi[k]], n[pi[k]], code[k], NP, EP, left, right, patch,
                                  child, theta, none, 0, stack)
    start = np.zeros(K + 1, np.int64)
    for k in range(K):
        start[k + 1] = start[k] + cnt[k]
    out_p = np.empty(start[K], np.int64)
    out_c = np.empty(start[K], np.int64)
    for blk in prange(nblk):
        stack = np.empty(256, np.int64)
        for k in range(blk * BLOCK, min(K, (blk + 1) * BLOCK)):
            _, stack = _walk(x[pi[k]], n[pi[k]], code[k], NP, EP, left, right, patch, child,
                             theta, out_c, start[k], stack)
            out_p[start[k]:start[k + 1]] = pi[k]
    return out_p, out_c
