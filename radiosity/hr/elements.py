"""Element quadtrees over the solver's root patches (struct of numpy arrays).

Every element is a triangle. Root patches are elements ``0 .. n_roots-1`` (one per solver-mesh
triangle, in that order); subdividing an element adds its four children (edge-midpoint split,
same winding) as four consecutive new ids. Each element carries its geometry (vertices [m], unit
normal, area [m^2], centroid), its place in the tree (parent, first child, level, root patch) and
its reflectance. Light quantities live in the solver, not here.
"""

from __future__ import annotations

import numpy as np

from .formfactor import QUAD_BARY

__all__ = ["Elements"]


class Elements:
    """Growable element store.

    Attributes (arrays of length :attr:`n`, views on the internal buffers)
    ----------------------------------------------------------------------
    verts (n, 3, 3) [m]; normal (n, 3) unit; area (n,) [m^2]; centroid (n, 3) [m];
    radius (n,) [m]: distance from the centroid to the farthest vertex;
    parent (n,) int64 (-1 for roots); child (n,) int64 first child id (-1 for leaves);
    level (n,) int64 (0 for roots); root (n,) int64 root patch; rho (n,) reflectance.
    """

    _fields = {"verts": ((3, 3), float), "normal": ((3,), float), "area": ((), float),
               "centroid": ((3,), float), "radius": ((), float), "parent": ((), np.int64),
               "child": ((), np.int64), "level": ((), np.int64), "root": ((), np.int64),
               "rho": ((), float)}

    def __init__(self, triangles: np.ndarray, rho: np.ndarray):
        tri = np.asarray(triangles, dtype=float).reshape(-1, 3, 3)
        k = len(tri)
        self.n = 0
        self._cap = max(16, 2 * k)
        self._buf = {name: np.zeros((self._cap,) + shape, dtype)
                     for name, (shape, dtype) in self._fields.items()}
        self.n_roots = k
        self._append(tri, np.full(k, -1), np.zeros(k, np.int64), np.arange(k),
                     np.asarray(rho, float).reshape(k))

    # ------------------------------------------------------------------ storage
    def __getattr__(self, name):
        buf = self.__dict__.get("_buf")
        if buf is not None and name in buf:
            return buf[name][: self.n]
        raise AttributeError(name)

    def _grow(self, need: int) -> None:
        if need <= self._cap:
            return
        cap = max(need, int(self._cap * 1.6))
        for name, arr in self._buf.items():
            new = np.zeros((cap,) + arr.shape[1:], arr.dtype)
            new[: self.n] = arr[: self.n]
            self._buf[name] = new
        self._cap = cap

    def _append(self, tri, parent, level, root, rho) -> np.ndarray:
        k = len(tri)
        self._grow(self.n + k)
        s = slice(self.n, self.n + k)
        b = self._buf
        cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        ln = np.linalg.norm(cr, axis=1)
        b["verts"][s] = tri
        b["normal"][s] = cr / np.where(ln > 0, ln, 1.0)[:, None]
        b["area"][s] = 0.5 * ln
        c = tri.mean(axis=1)
        b["centroid"][s] = c
        b["radius"][s] = np.linalg.norm(tri - c[:, None], axis=2).max(axis=1)
        b["parent"][s] = parent
        b["child"][s] = -1
        b["level"][s] = level
        b["root"][s] = root
        b["rho"][s] = rho
        ids = np.arange(self.n, self.n + k)
        self.n += k
        return ids

    # ------------------------------------------------------------------ tree ops
    def subdivide(self, ids: np.ndarray) -> np.ndarray:
        """Split the leaves ``ids`` (unique, currently leaves) 1 -> 4.

        Returns ``(len(ids), 4)`` child ids. Already-split elements are returned unchanged (their
        existing children), so callers may pass any element.
        """
        ids = np.unique(np.asarray(ids, dtype=np.int64))
        out = np.zeros((len(ids), 4), np.int64)
        done = self._buf["child"][ids] >= 0
        out[done] = self._buf["child"][ids[done], None] + np.arange(4)
        todo = ids[~done]
        if len(todo):
            t = self._buf["verts"][todo]
            v0, v1, v2 = t[:, 0], t[:, 1], t[:, 2]
            m01, m12, m20 = 0.5 * (v0 + v1), 0.5 * (v1 + v2), 0.5 * (v2 + v0)
            kids = np.stack([np.stack([v0, m01, m20], 1), np.stack([m01, v1, m12], 1),
                             np.stack([m20, m12, v2], 1), np.stack([m01, m12, m20], 1)], axis=1)
            rep = np.repeat(todo, 4)
            new = self._append(kids.reshape(-1, 3, 3), rep, self._buf["level"][rep] + 1,
                               self._buf["root"][rep], self._buf["rho"][rep])
            self._buf["child"][todo] = new[::4]
            out[~done] = new.reshape(-1, 4)
        return out

    @property
    def is_leaf(self) -> np.ndarray:
        return self.child < 0

    def children(self, ids: np.ndarray) -> np.ndarray:
        """(k, 4) child ids of internal elements ``ids``."""
        return self.child[ids][:, None] + np.arange(4)

    def quad_points(self, ids: np.ndarray) -> np.ndarray:
        """(k, 3, 3) the degree-2 quadrature points of elements ``ids`` [m]."""
        return np.einsum("qj,kjc->kqc", QUAD_BARY, self.verts[ids])

    def sample_points(self, ids: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Points on elements: ``uv`` (k, s, 2) in the unit square, folded into the triangle.

        Returns (k, s, 3) [m]: uniform area density for uniform ``uv``.
        """
        u, v = uv[..., 0], uv[..., 1]
        flip = u + v > 1
        u = np.where(flip, 1 - u, u)
        v = np.where(flip, 1 - v, v)
        t = self.verts[ids]
        return (t[:, None, 0] + u[..., None] * (t[:, None, 1] - t[:, None, 0])
                + v[..., None] * (t[:, None, 2] - t[:, None, 0]))

    def leaves(self) -> np.ndarray:
        return np.flatnonzero(self.child < 0)

    def ancestors_matrix(self):
        """Sparse (n, n) 0/1 matrix ``A[i, j] = 1`` iff ``j`` is ``i`` or an ancestor of ``i``."""
        import scipy.sparse as sp
        n = self.n
        idx = np.arange(n)
        cur = idx
        rows, cols = [idx], [idx]
        par = self.parent
        while True:
            p = par[cur]
            keep = p >= 0
            if not keep.any():
                break
            idx, cur = idx[keep], p[keep]
            rows.append(idx)
            cols.append(cur)
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        return sp.csr_matrix((np.ones(len(r)), (r, c)), shape=(n, n))
