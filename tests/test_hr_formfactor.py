"""Form factors of the hierarchical radiosity core against closed forms and reciprocity."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.hr.formfactor import (_point_triangle_reference, point_disc_approx, point_triangle,
                                     triangle_triangle)


def _rect(o, u, v):
    o, u, v = (np.asarray(a, float) for a in (o, u, v))
    return [np.array([o, o + u, o + u + v]), np.array([o, o + u + v, o + v])]


def _rect_ff(R, S, levels):
    """Area-weighted F(R -> S) of two rectangles given as triangle pairs."""
    areas = [0.5 * np.linalg.norm(np.cross(t[1] - t[0], t[2] - t[0])) for t in R]
    return sum(a * sum(triangle_triangle(r, s, levels) for s in S) for a, r in zip(areas, R)) / sum(areas)


def parallel_closed_form(a, b, c):
    """Directly opposed parallel rectangles a x b at distance c (Howell's catalogue C-11)."""
    X, Y = a / c, b / c
    return 2 / (np.pi * X * Y) * (np.log(np.sqrt((1 + X * X) * (1 + Y * Y) / (1 + X * X + Y * Y)))
                                  + X * np.sqrt(1 + Y * Y) * np.arctan(X / np.sqrt(1 + Y * Y))
                                  + Y * np.sqrt(1 + X * X) * np.arctan(Y / np.sqrt(1 + X * X))
                                  - X * np.arctan(X) - Y * np.arctan(Y))


def perpendicular_closed_form(w, h, l):
    """Perpendicular rectangles sharing an edge of length l: from the w x l one to the h x l one
    (Howell C-14), W = w/l, H = h/l."""
    W, H = w / l, h / l
    A = (1 + W * W) * (1 + H * H) / (1 + W * W + H * H)
    B = W * W * (1 + W * W + H * H) / ((1 + W * W) * (W * W + H * H))
    C = H * H * (1 + H * H + W * W) / ((1 + H * H) * (H * H + W * W))
    return 1 / (np.pi * W) * (W * np.arctan(1 / W) + H * np.arctan(1 / H)
                              - np.sqrt(H * H + W * W) * np.arctan(1 / np.sqrt(H * H + W * W))
                              + 0.25 * np.log(A * B ** (W * W) * C ** (H * H)))


@pytest.mark.parametrize("a,b,c", [(1.0, 1.0, 1.0), (2.0, 0.5, 0.3), (0.4, 0.4, 2.0)])
def test_parallel_rectangles_match_closed_form(a, b, c):
    R = _rect([0, 0, 0], [a, 0, 0], [0, b, 0])           # faces +z
    S = _rect([0, 0, c], [0, b, 0], [a, 0, 0])           # faces -z
    got = _rect_ff(R, S, 4)
    assert got == pytest.approx(parallel_closed_form(a, b, c), rel=1e-4)


@pytest.mark.parametrize("w,h,l", [(1.0, 1.0, 1.0), (0.5, 2.0, 1.0), (2.0, 0.3, 0.7)])
def test_perpendicular_rectangles_share_edge(w, h, l):
    # receiver: floor x in [0,w], y in [0,l], facing +z; sender: wall x = 0, z in [0,h], facing +x
    R = _rect([0, 0, 0], [w, 0, 0], [0, l, 0])
    S = _rect([0, 0, 0], [0, l, 0], [0, 0, h])
    got = _rect_ff(R, S, 4)
    assert got == pytest.approx(perpendicular_closed_form(w, h, l), rel=1e-3)


def test_reciprocity_random_pairs():
    rng = np.random.default_rng(3)
    for _ in range(10):
        t1 = rng.normal(size=(3, 3))
        t2 = rng.normal(size=(3, 3)) + np.array([0, 0, 3.0])
        n1 = np.cross(t1[1] - t1[0], t1[2] - t1[0])
        n2 = np.cross(t2[1] - t2[0], t2[2] - t2[0])
        # orient both to face each other
        if np.dot(n1, t2.mean(0) - t1.mean(0)) < 0:
            t1 = t1[[0, 2, 1]]
        if np.dot(n2, t1.mean(0) - t2.mean(0)) < 0:
            t2 = t2[[0, 2, 1]]
        a1 = 0.5 * np.linalg.norm(np.cross(t1[1] - t1[0], t1[2] - t1[0]))
        a2 = 0.5 * np.linalg.norm(np.cross(t2[1] - t2[0], t2[2] - t2[0]))
        f12 = triangle_triangle(t1, t2, 4)
        f21 = triangle_triangle(t2, t1, 4)
        assert a1 * f12 == pytest.approx(a2 * f21, rel=2e-3, abs=1e-12)


def test_point_triangle_agrees_with_reference_and_far_field():
    rng = np.random.default_rng(5)
    k = 20000
    x = rng.normal(size=(k, 3))
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    tri = rng.normal(size=(k, 3, 3))
    np.testing.assert_allclose(point_triangle(x, n, tri), _point_triangle_reference(x, n, tri),
                               atol=1e-13)
    # far away a small facing triangle behaves like cos cos A / (pi r^2)
    t = np.array([[[0, 0, 10.0], [0.01, 0, 10.0], [0, 0.01, 10.0]]])[:, [0, 2, 1]]
    f = point_triangle(np.zeros((1, 3)), np.array([[0, 0, 1.0]]), t)
    ref = point_disc_approx(np.zeros((1, 3)), np.array([[0, 0, 1.0]]), t.mean(1),
                            np.array([[0, 0, -1.0]]), np.array([0.5e-4]))
    assert f[0] == pytest.approx(ref[0], rel=1e-5)


def test_horizon_clipping_halves_a_straddling_square():
    # a wall square straddling the receiver's tangent plane: only its upper half is seen,
    # so F equals the closed form of the upper half alone (point at the foot, a differential
    # area on the floor at the wall's base line centre would be singular: use an offset point)
    x = np.array([[0.5, 0.0, 0.0]])
    n = np.array([[0.0, 0.0, 1.0]])
    full = _rect([0, 1, -1], [1, 0, 0], [0, 0, 2])     # y = 1 plane, z in [-1, 1], faces -y
    upper = _rect([0, 1, 0], [1, 0, 0], [0, 0, 1])
    f_full = sum(point_triangle(x, n, t[None])[0] for t in full)
    f_up = sum(point_triangle(x, n, t[None])[0] for t in upper)
    assert f_up > 0
    assert f_full == pytest.approx(f_up, rel=1e-12)


def test_compiled_rows_agree_with_the_numpy_form():
    """The compiled rows give point_triangle's values to rounding (random triangles all around
    the receiver, half crossing its horizon, some behind it)."""
    from radiosity.hr import formfactor
    from radiosity.hr.gather_kernels import point_triangle_rows

    rng = np.random.default_rng(3)
    k = 20000
    x = rng.random((k, 3))
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    tri = rng.random((k, 3, 3)) * 2 - 0.5
    ref = formfactor._point_triangle(x, n, tri)
    got = point_triangle_rows(x, n, tri)
    assert (ref > 0).mean() > 0.3 and (ref == 0).mean() > 0.3
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(formfactor.point_triangle(x, n, tri), ref, rtol=1e-12, atol=1e-15)


def test_form_factors_do_not_depend_on_what_imported_numba():
    """The compiled rows run once the process turns them on (:func:`radiosity.compiled.enable`,
    as a lightmap solve does), not because something else imported numba: they differ from
    the numpy form in the last bits, and results must not depend on a process's history."""
    import subprocess
    import sys

    code = ("import hashlib, sys, numpy as np\n"
            "if sys.argv[1] == 'numba': import numba\n"
            "if sys.argv[1] == 'enable': from radiosity.compiled import enable; enable()\n"
            "from radiosity.hr.formfactor import point_triangle\n"
            "rng = np.random.default_rng(3); k = 20000\n"
            "x = rng.random((k, 3)); n = rng.normal(size=(k, 3))\n"
            "n /= np.linalg.norm(n, axis=1)[:, None]; tri = rng.random((k, 3, 3)) * 2 - 0.5\n"
            "print(hashlib.sha256(point_triangle(x, n, tri).tobytes()).hexdigest())\n")
    digest = {m: subprocess.run([sys.executable, "-c", code, m], capture_output=True, text=True,
                                check=True).stdout.split()[-1] for m in ("plain", "numba", "enable")}
    assert digest["numba"] == digest["plain"]
    assert digest["enable"] != digest["plain"]        # the compiled form is really taken then
