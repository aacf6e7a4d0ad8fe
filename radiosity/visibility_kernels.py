"""Compiled ray preparation for :meth:`radiosity.visibility.Occluders.occluded` (numba).

:func:`prepare_segments` turns a range of segments (float64 world endpoints, optional unit
normals) into the float32 rays Embree traces -- recentre, per-ray epsilon, endpoint offsets,
length, the emulated ``tnear`` and ``tfar`` -- in one pass per ray, written into caller-owned
buffers and compacted to the rays that reach Embree. The numpy form of the same steps made ~25
passes over each chunk with a temporary per step and cost as much as Embree itself on the
solve's rays (bench/visibility). The arithmetic is the numpy form's, operation by operation in
float32 (a three-term dot product summed left to right, as ``np.einsum`` does), so the rays --
and the occluded flags -- are bit-identical to it. Compiled on first use and cached on disk
(``cache=True``); ``nogil``, so the pool's threads prepare chunks in parallel.
"""

from __future__ import annotations

import math

import numpy as np

from . import compiled  # noqa: F401  (numba's environment, before numba is imported)
from numba import njit  # noqa: E402

__all__ = ["prepare_segments"]

_F1 = np.float32(1.0)
_F2 = np.float32(2.0)
_F0 = np.float32(0.0)


@njit(cache=True, nogil=True)
def _eps_of(x, y, z, eps, rel):
    """float32 of ``max(eps, rel * largest |coordinate|)``, in float64 (``Occluders._ray_eps``)."""
    a = max(max(abs(np.float64(x)), abs(np.float64(y))), abs(np.float64(z)))
    return np.float32(max(eps, rel * a))


@njit(cache=True, nogil=True)
def _toward(nrm, i, tx, ty, tz, e):
    """``(finite, offset)``: float32 normal ``nrm[i]`` times ``e``, signed to the side
    ``(tx, ty, tz)`` points to (``+e`` on the plane itself); ``finite`` False (and no offset)
    when the normal holds a non-finite value. Negating ``t`` negates its dot product exactly, so
    ``t = -d`` is the numpy form's ``n . d > 0`` test bit for bit."""
    a, b, c = nrm[i, 0], nrm[i, 1], nrm[i, 2]
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        return False, _F0, _F0, _F0
    nx, ny, nz = np.float32(a), np.float32(b), np.float32(c)
    s = -e if nx * tx + ny * ty + nz * tz < _F0 else e
    return True, nx * s, ny * s, nz * s


@njit(cache=True, nogil=True)
def prepare_segments(o, q, n_o, n_q, has_no, has_nq, centre, eps, rel, eps_q_single,
                     start, stop, org, d, tfar, index):
    """Prepare segments ``start..stop`` of ``o`` (k, 3) -> ``q`` (k, 3), or (1, 3) for one
    common target with its epsilon ``eps_q_single`` (< 0: per segment). Writes the rays that
    reach Embree into ``org``/``d`` (float32 (m, 3)), ``tfar`` (m,) and their segment index
    minus ``start`` into ``index``; returns ``(count, bad)``, ``bad`` a bit set of the inputs
    holding a non-finite value (1 origins, 2 targets, 4 origin normals, 8 target normals)."""
    n = 0
    bad = 0
    single = q.shape[0] == 1
    cx, cy, cz = centre[0], centre[1], centre[2]
    for i in range(start, stop):
        j = 0 if single else i
        ox, oy, oz = o[i, 0], o[i, 1], o[i, 2]
        qx, qy, qz = q[j, 0], q[j, 1], q[j, 2]
        if not (math.isfinite(ox) and math.isfinite(oy) and math.isfinite(oz)):
            bad |= 1
            continue
        if not (math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz)):
            bad |= 2
            continue
        lx, ly, lz = np.float32(ox - cx), np.float32(oy - cy), np.float32(oz - cz)
        tx, ty, tz = np.float32(qx - cx), np.float32(qy - cy), np.float32(qz - cz)
        eo = _eps_of(lx, ly, lz, eps, rel)
        eq = np.float32(eps_q_single) if eps_q_single >= 0 else _eps_of(tx, ty, tz, eps, rel)
        dx, dy, dz = tx - lx, ty - ly, tz - lz
        if has_no:  # the origin moves toward the target's side of its surface
            ok, sx, sy, sz = _toward(n_o, i, dx, dy, dz, eo)
            if not ok:
                bad |= 4
                continue
            lx, ly, lz = lx + sx, ly + sy, lz + sz
            dx, dy, dz = dx - sx, dy - sy, dz - sz
        if has_nq:  # the target moves toward the origin's side of its surface (along -d)
            ok, sx, sy, sz = _toward(n_q, i, -dx, -dy, -dz, eq)
            if not ok:
                bad |= 8
                continue
            dx, dy, dz = dx + sx, dy + sy, dz + sz
        length = np.float32(math.sqrt(dx * dx + dy * dy + dz * dz))
        if not length > _F2 * (eo + eq):
            continue
        # emulated tnear = eps_o: start eps_o along d; stop eps_q before the target
        step = eo / length
        tf = (_F1 - step) - eq / length
        if not tf > _F0:
            continue
        org[n, 0] = dx * step + lx
        org[n, 1] = dy * step + ly
        org[n, 2] = dz * step + lz
        d[n, 0], d[n, 1], d[n, 2] = dx, dy, dz
        tfar[n] = tf
        index[n] = i - start
        n += 1
    return n, bad
