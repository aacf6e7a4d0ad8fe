"""Invariants and accuracy of the intensity reconstructions (radiosity.gonio)."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.gonio import DEFAULT_MODEL, FAST_MODEL, MODEL_NAMES, AngularTable, build_model
from radiosity.gonio.analytic import DISTRIBUTIONS, sample_table
from radiosity.gonio.igloo import IglooIndex
from radiosity.gonio.kernels import paper_support, zonal_kernel
from radiosity.gonio.model import integrate_sphere
from radiosity.gonio.tabulated import fibonacci_sphere
from radiosity.gonio.table import canonical_directions

POLAR = np.arange(0.0, 180.1, 5.0)
PLANES = np.arange(0.0, 360.0, 15.0)
DIRS = fibonacci_sphere(30000)


def rms_error(model, dist) -> float:
    truth = dist(DIRS)
    return float(np.sqrt(np.mean((model(DIRS) - truth) ** 2)) / truth.max())


# ------------------------------------------------------------------------------ the paper
def test_paper_support_is_cos_of_0_6_ds_not_its_inverse():
    # the paper's own example: ds = 30 deg gives rho = 0.951 = cos(18 deg)
    assert paper_support(np.radians(30.0)) == pytest.approx(0.951, abs=5e-4)


@pytest.mark.parametrize("degree", [1, 2, 4])
@pytest.mark.parametrize("rho", [0.5, 0.951, 0.999])
def test_zonal_kernel_integrates_to_one(rho, degree):
    # integral over the sphere of K(X . X_i) = 2 pi * int_{-1}^{1} K(t) dt
    t = np.linspace(rho, 1.0, 200001)
    integral = 2 * np.pi * np.trapezoid(zonal_kernel(t, rho, degree), t)
    assert integral == pytest.approx(1.0, rel=1e-6)
    assert zonal_kernel(np.array([rho - 1e-3, -1.0]), rho, degree).max() == 0.0


def test_kernel_paper_flux_is_dw_times_sum_and_matches_the_integral():
    table = sample_table(DISTRIBUTIONS["cos^1"], np.arange(0.0, 180.1, 15.0),
                         np.arange(0.0, 360.0, 30.0))
    model = build_model("kernel-paper", table)
    assert model.flux() == pytest.approx(model.dw * model.values.sum())
    assert integrate_sphere(model, table) == pytest.approx(model.flux(), rel=2e-3)


# ------------------------------------------------------------------- every model's invariants
def asymmetric_table() -> AngularTable:
    return sample_table(DISTRIBUTIONS["lobe12"], POLAR, PLANES, noise=0.03, seed=5)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_models_are_non_negative_and_finite(name):
    table = sample_table(DISTRIBUTIONS["cos^20"], POLAR, PLANES, noise=0.03, seed=1)
    values = build_model(name, table)(DIRS)
    assert np.all(np.isfinite(values)) and values.min() >= 0.0


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_bilateral_input_gives_bilateral_output(name):
    # lobe in the C0 plane: I(x, y, z) = I(x, -y, z); noise mirrored too
    dist = DISTRIBUTIONS["lobe12"]
    half = sample_table(dist, POLAR, PLANES, noise=0.03, seed=2).candela
    mirrored = half.copy()
    n = PLANES.size
    for j in range(1, n):
        mirrored[j] = half[n - j] if j > n // 2 else half[j]
    mirrored[-1] = mirrored[0]
    table = AngularTable(POLAR, np.append(PLANES, 360.0), mirrored)
    model = build_model(name, table)
    d = DIRS[:5000]
    flipped = d * np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(model(d), model(flipped), rtol=1e-7, atol=1e-9 * mirrored.max())


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_rotational_input_gives_rotational_output(name):
    table = sample_table(DISTRIBUTIONS["cos^20"], POLAR, np.array([0.0]), noise=0.03, seed=3)
    model = build_model(name, table)
    d = DIRS[:3000]
    angle = np.radians(37.0)
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                    [0, 0, 1]])
    np.testing.assert_allclose(model(d), model(d @ rot.T), rtol=1e-6,
                               atol=1e-6 * table.candela_max)


@pytest.mark.parametrize("name,noise", [("kernel", 0.0), ("kernel", 0.05), ("tabulated", 0.0),
                                        ("tabulated", 0.02)])
@pytest.mark.parametrize("dist", ["cos^20", "batwing", "lobe12"])
def test_flux_within_half_a_percent_of_the_truth(name, dist, noise):
    table = sample_table(DISTRIBUTIONS[dist], POLAR, PLANES, noise=noise, seed=4)
    model = build_model(name, table)
    # the tabulated flux is exact (its grid's integral); the kernel's is integrated finely
    flux = model.flux() if name == "tabulated" else integrate_sphere(model, table, 0.5, 2.0)
    assert flux == pytest.approx(DISTRIBUTIONS[dist].flux, rel=5e-3)


@pytest.mark.parametrize("dist", ["cos^20", "batwing", "lobe12"])
@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_kernel_fit_preserves_the_table_flux(dist, noise):
    # its flux row holds the table's own flux (the bilinear integral a report states)
    table = sample_table(DISTRIBUTIONS[dist], POLAR, PLANES, noise=noise, seed=4)
    model = build_model("kernel-fit", table)
    assert model.flux() == pytest.approx(table.flux(), rel=5e-3)
    assert integrate_sphere(model, table) == pytest.approx(table.flux(), rel=5e-3)


def test_zero_outside_the_measured_range():
    # a 0..90 downlight table: the upper hemisphere is dark for every model
    polar = np.arange(0.0, 90.1, 5.0)
    cd = np.repeat((1000 * np.cos(np.radians(polar)) ** 2)[None, :], PLANES.size + 1, axis=0)
    table = AngularTable(polar, np.append(PLANES, 360.0), cd)
    up = DIRS[DIRS[:, 2] > 0.01]
    for name in MODEL_NAMES:
        if name == "kernel-paper":
            continue  # the published sum smears its kernels across the edge (shown below)
        assert build_model(name, table)(up).max() == 0.0, name
    # the paper's method, exactly: kernels at gamma 85 reach past the horizon
    leak = build_model("kernel-paper", table)(up)
    assert 0.0 < leak.max() < 0.01 * table.candela_max


# ------------------------------------------------------------------------- the default model
@pytest.mark.parametrize("dist", list(DISTRIBUTIONS))
def test_default_model_no_worse_than_bilinear_on_clean_data(dist):
    table = sample_table(DISTRIBUTIONS[dist], POLAR, PLANES)
    ours = rms_error(build_model(DEFAULT_MODEL, table), DISTRIBUTIONS[dist])
    baseline = rms_error(build_model("bilinear", table), DISTRIBUTIONS[dist])
    assert ours <= baseline


@pytest.mark.parametrize("dist", list(DISTRIBUTIONS))
def test_default_model_better_than_bilinear_on_noisy_data(dist):
    table = sample_table(DISTRIBUTIONS[dist], POLAR, PLANES, noise=0.05, seed=11)
    ours = rms_error(build_model(DEFAULT_MODEL, table), DISTRIBUTIONS[dist])
    baseline = rms_error(build_model("bilinear", table), DISTRIBUTIONS[dist])
    assert ours < 0.9 * baseline


def test_default_model_reproduces_a_quadratic_exactly():
    # order-2 local polynomial in the table's angles: quadratic data are reproduced away from
    # the poles (no cut-off: all values well above 0), up to the ridge that keeps degenerate
    # neighbourhoods stable (a bias of order 1e-6)
    polar = np.arange(0.0, 180.1, 5.0)
    t = np.radians(polar)
    planes = np.arange(0.0, 360.0, 15.0)
    cd = np.repeat(500 + 300 * t[None, :] - 40 * t[None, :] ** 2, planes.size, axis=0)
    table = AngularTable(polar, np.append(planes, 360.0), np.vstack([cd, cd[:1]]))
    model = build_model("kernel", table, order=2, support=2.5)
    g = np.linspace(20.0, 160.0, 57)
    c = np.linspace(3.0, 357.0, 41)
    d = canonical_directions(g[:, None], c[None, :]).reshape(-1, 3)
    tt = np.radians(np.repeat(g, c.size))
    np.testing.assert_allclose(model(d), 500 + 300 * tt - 40 * tt ** 2, rtol=1e-5)


def test_default_model_is_continuous():
    table = sample_table(DISTRIBUTIONS["lobe12"], POLAR, PLANES, noise=0.02, seed=6)
    model = build_model(DEFAULT_MODEL, table)
    rng = np.random.default_rng(0)
    d = DIRS[:4000]
    step = rng.standard_normal(d.shape)
    step -= np.sum(step * d, axis=1, keepdims=True) * d
    step /= np.linalg.norm(step, axis=1, keepdims=True)
    near = d + 1e-6 * step
    near /= np.linalg.norm(near, axis=1, keepdims=True)
    jump = np.abs(model(near) - model(d))
    # C1: a 1e-6 rad move changes the value by about gradient * 1e-6, never by a jump
    assert jump.max() < 1e-6 * 50 * table.candela_max


# ------------------------------------------------------------------------- tabulated path
def test_tabulated_states_its_error_against_its_source():
    table = sample_table(DISTRIBUTIONS["lobe12"], POLAR, PLANES)
    source = build_model("kernel", table)
    fast = build_model(FAST_MODEL, table, source=source)
    assert fast.source is source
    assert 0.0 < fast.error["rms"] < 1e-3
    # measured independently here
    d = DIRS[::3]
    diff = fast(d) - source(d)
    assert np.sqrt(np.mean(diff ** 2)) / source(d).max() < 3 * fast.error["rms"] + 1e-6
    assert fast.flux() == pytest.approx(fast.grid.flux())
    assert fast.flux() == pytest.approx(integrate_sphere(fast, table), rel=2e-3)


def test_tabulated_non_periodic_type_b_range():
    rot = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    polar = np.arange(0.0, 180.1, 10.0)
    planes = np.arange(-90.0, 90.1, 10.0)
    cd = 100 + np.outer(np.cos(np.radians(planes)), np.sin(np.radians(polar))) * 900
    table = AngularTable(polar, planes, cd, rotation=rot, periodic=False)
    fast = build_model("tabulated", table, source="bilinear")
    bil = build_model("bilinear", table)
    np.testing.assert_allclose(fast(DIRS), bil(DIRS), atol=2e-3 * cd.max())


# --------------------------------------------------------------------------------- igloo
@pytest.mark.parametrize("name", ["kernel", "kernel-paper", "kernel-fit"])
def test_igloo_lists_hold_every_kernel_that_reaches_a_query(name):
    table = sample_table(DISTRIBUTIONS["batwing"], POLAR, PLANES)
    model = build_model(name, table)
    index: IglooIndex = model.index
    d = DIRS[::10]
    q, k = index.pairs(d)
    listed = set(zip(q.tolist(), k.tolist()))
    # brute force: every (query, kernel) with a non-zero weight must be listed
    if name == "kernel":
        model._fit_order = model.order  # evaluate through all kernels, then compare
        c = d @ table.rotation
        theta_q = np.arccos(np.clip(-c[:, 2], -1, 1))
        phi_q = np.arctan2(c[:, 1], c[:, 0])
        a = np.mod(model._phi[None, :] - phi_q[:, None] + np.pi, 2 * np.pi) - np.pi
        a = np.where(model._pole[None, :], 0.0, a)
        b = model._theta[None, :] - theta_q[:, None]
        reach = (a * model._inv_h[None, :, 0]) ** 2 + (b * model._inv_h[None, :, 1]) ** 2 < 1
    elif name == "kernel-paper":
        reach = d @ model.centres.T > model.rho
    else:
        t = d @ model.centres.T
        u = np.einsum("qj,kj->qk", d, model._axes[:, 0])
        v = np.einsum("qj,kj->qk", d, model._axes[:, 1])
        reach = (u ** 2 + v ** 2 < 1) & (t > 0)
    needed = set(zip(*np.nonzero(reach)))
    assert needed <= listed
    assert index.mean_list_length < 0.25 * model.centres.shape[0]  # and it does prune


def test_unknown_model_name_is_a_clear_error():
    table = sample_table(DISTRIBUTIONS["cos^1"], POLAR, PLANES)
    with pytest.raises(ValueError, match="unknown model 'nope'; choose one of"):
        build_model("nope", table)


# ------------------------------------------------- issue 12 §4: a subset of bench/photometry
_IRREGULAR_POLAR = np.concatenate([np.arange(0, 30, 2.5), np.arange(30, 90, 5.0),
                                   np.arange(90, 180.1, 10.0)])
_QUADRANT = np.arange(0.0, 90.1, 15.0)


def _quadrant_table(dist, noise, seed) -> AngularTable:
    from usdgonio.photometry.symmetry import expand_planes

    stored = sample_table(dist, POLAR, _QUADRANT, noise, seed)
    planes, values, _ = expand_planes(_QUADRANT, stored.candela[:_QUADRANT.size], "quadrant")
    return AngularTable(POLAR, planes, values)


@pytest.mark.parametrize("dist,grid,noise,seed", [
    ("cos^1", "axial", 0.05, 1),           # the Lambertian one-plane file
    ("cos^20", "axial", 0.05, 1),          # and its spot
    ("cos^20", "axial 10", 0.0, 0),        # a clean coarse line is interpolated
    ("batwing", "axial irregular", 0.10, 1),
    ("batwing", "quadrant", 0.10, 2),
    ("lobe12", "full irregular", 0.10, 1),  # supports chosen per angular direction
    ("lobe12", "full irregular", 0.0, 0),  # clean: scored between its nodes (leave-one-out
                                           # chose 3 polar steps, 1.004x bilinear's error)
    ("batwing", "axial irregular", 0.02, 1),  # a noisy line scored between its nodes too
])
def test_default_model_meets_the_bench_goal_on_a_subset(dist, grid, noise, seed):
    # bench/photometry's goal per table: no worse than bilinear clean, better noisy
    truth = DISTRIBUTIONS[dist]
    if grid == "quadrant":
        table = _quadrant_table(truth, noise, seed)
    elif grid == "full irregular":
        planes = np.array([0, 10, 20, 30, 45, 60, 75, 90, 105, 120, 135, 150, 165, 180, 200,
                           225, 250, 270, 290, 315, 340], float)
        table = sample_table(truth, _IRREGULAR_POLAR, planes, noise, seed)
    else:
        polar = {"axial": POLAR, "axial 10": np.arange(0.0, 180.1, 10.0),
                 "axial irregular": _IRREGULAR_POLAR}[grid]
        table = sample_table(truth, polar, np.array([0.0]), noise, seed)
    ours = rms_error(build_model(DEFAULT_MODEL, table), truth)
    baseline = rms_error(build_model("bilinear", table), truth)
    assert ours <= baseline if noise == 0 else ours < baseline


def test_rotational_model_is_even_through_the_pole_and_keeps_clean_flux():
    # one plane: smoothed along gamma, mirrored through the pole (C1 there on the sphere)
    truth = DISTRIBUTIONS["cos^20"]
    model = build_model(DEFAULT_MODEL, sample_table(truth, POLAR, np.array([0.0])))
    assert model.axial is not None
    g = np.radians(np.array([1e-3, 0.5, 1.0]))
    near = model.axial(g)
    np.testing.assert_allclose(near, model.axial(-g), rtol=1e-12)
    assert abs(near[0] - model.axial(np.array([0.0]))[0]) < 1e-6 * near[0]
    table = sample_table(truth, POLAR, np.array([0.0]))
    assert integrate_sphere(model, table, 0.5, 2.0) == pytest.approx(truth.flux, rel=5e-3)


# --------------------------------------------------------------------- the measured nodes
def _at_nodes(model, table) -> np.ndarray:
    return model(table.node_directions().reshape(-1, 3)).reshape(table.candela.shape)


@pytest.mark.parametrize("dist,polar,planes,missed", [
    ("batwing", np.arange(0.0, 180.1, 10.0), np.array([0.0]), 1e-4),   # one plane: axial fit
    ("lobe12", np.arange(0.0, 180.1, 10.0), np.arange(0.0, 360.0, 30.0), 1e-2),
])
def test_default_model_passes_through_a_clean_tables_nodes(dist, polar, planes, missed):
    # a local quadratic over several samples misses them (up to 9 % on real catalogue files):
    # the residual at the nodes is added back, so a clean table is interpolated exactly
    table = sample_table(DISTRIBUTIONS[dist], polar, planes)
    model = build_model(DEFAULT_MODEL, table)
    assert np.abs(model._residual).max() > missed * table.candela_max  # what the fit missed
    np.testing.assert_allclose(_at_nodes(model, table), table.candela,
                               atol=1e-9 * table.candela_max)


@pytest.mark.parametrize("dist,polar,planes", [
    ("batwing", np.arange(0.0, 180.1, 5.0), np.array([0.0])),
    ("lobe12", POLAR, PLANES),
])
def test_default_model_keeps_a_noisy_tables_nodes_within_the_noise_band(dist, polar, planes):
    from radiosity.gonio.mls import NODE_BAND

    table = sample_table(DISTRIBUTIONS[dist], polar, planes, noise=0.10, seed=3)
    model = build_model(DEFAULT_MODEL, table)
    assert model.noise > 0.05
    change = np.abs(_at_nodes(model, table) - table.candela)
    band = NODE_BAND * model.noise * table.candela
    assert np.all(change <= band + 1e-9 * table.candela_max)
    assert np.any(change > 0.5 * band)  # it does smooth: nodes move, up to the band


def test_shipped_downlight_keeps_its_cut_off():
    # the Slater stage's ERCO double-focus downlight: 19 nodes on one plane, read as 8 % noise;
    # the 40 deg node at its cut-off (561 -> 169 cd from 35 to 40 deg) was smoothed to 223 cd
    from pathlib import Path

    from radiosity.gonio.mls import NODE_BAND
    from usdgonio.photometry import read_photometry

    root = Path(__file__).resolve().parents[1]
    table = read_photometry(root / "stages/photometry/rp_defined_diffuse.ies").table
    model = build_model(DEFAULT_MODEL, table)
    got = _at_nodes(model, table)[0]
    lit = table.candela[0] > 0.05 * table.candela_max
    change = np.abs(got - table.candela[0])[lit] / table.candela[0][lit]
    assert change.max() <= NODE_BAND * model.noise + 1e-9
    assert abs(got[8] / table.candela[0, 8] - 1) < 0.17   # 40 deg: was +32 %


# ------------------------------------------- between the nodes: supports, tabulation, flux
def test_default_model_between_planes_beats_bilinear():
    # a lobe on 20 deg planes predicts the planes half-way between them (the corpus's
    # every-other-plane hold-out): a support that only nodes were scored on (1.5 steps: two
    # planes feed the quadratic half-way) was no better than bilinear there
    full = sample_table(DISTRIBUTIONS["lobe12"], POLAR, np.arange(0.0, 360.0, 10.0))
    keep = np.arange(full.plane_deg.size) % 2 == 0
    reduced = AngularTable(POLAR, full.plane_deg[keep], full.candela[keep])
    held, truth = full.node_directions()[~keep].reshape(-1, 3), full.candela[~keep].ravel()
    model = build_model(DEFAULT_MODEL, reduced)
    assert np.min(model.support) >= 1.75

    def err(m):
        return np.sqrt(np.mean((m(held) - truth) ** 2))

    assert err(model) < 0.6 * err(build_model("bilinear", reduced))


def _random_directions(n: int, seed: int) -> np.ndarray:
    d = np.random.default_rng(seed).standard_normal((n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("dist,noise", [("lobe12", 0.0), ("cos^20", 0.05)])
def test_tabulated_follows_the_kernel_at_random_directions(dist, noise):
    # the solver's fast path is what a solve evaluates: its error is the user's error
    table = sample_table(DISTRIBUTIONS[dist], POLAR, PLANES, noise=noise, seed=8)
    source = build_model("kernel", table)
    fast = build_model(FAST_MODEL, table, source=source, error_samples=0)
    d = _random_directions(30000, 9)
    ref = source(d)
    diff = np.abs(fast(d) - ref) / ref.max()
    assert np.sqrt(np.mean(diff ** 2)) < 3e-5 and diff.max() < 5e-4
    from radiosity.gonio.tabulated import MAX_VALUES

    assert fast.grid.candela.size <= MAX_VALUES
    # adaptive: refined beyond the 0.5 x 1 deg start, at less than half the cost of the finest
    # step everywhere
    n_plane, n_polar = fast.grid.candela.shape
    assert n_plane * n_polar > 361 * 361
    finest = (180 / np.diff(fast.grid.polar_deg).min() + 1) * (360 / np.diff(
        fast.grid.plane_deg).min() + 1)
    assert n_plane * n_polar < 0.5 * finest


def test_tabulated_lookup_on_a_non_uniform_grid_is_bilinear():
    # the index-arithmetic lookup against a search-based bilinear interpolant on the same grid
    from radiosity.gonio.bilinear import bilinear_lookup
    from radiosity.gonio.tabulated import TabulatedModel

    rng = np.random.default_rng(4)
    polar = np.unique(np.r_[0.0, np.sort(rng.uniform(0, 180, 60)), 180.0])
    plane = np.unique(np.r_[0.0, np.sort(rng.uniform(0, 360, 40)), 360.0])
    values = rng.uniform(0, 100, (plane.size, polar.size))
    values[-1] = values[0]
    table = AngularTable(polar, plane, values)
    fast = TabulatedModel.from_grid(table, polar, plane, values)
    d = _random_directions(20000, 5)
    p, c = table.table_angles(d)
    np.testing.assert_allclose(fast(d), bilinear_lookup(polar, plane, values, p, c),
                               rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("plane_deg", [PLANES, np.array([0.0])])
def test_flux_kept_exactly_by_the_fast_path_and_preserve_flux(plane_deg):
    table = sample_table(DISTRIBUTIONS["lobe12" if plane_deg.size > 1 else "cos^20"], POLAR,
                         plane_deg, noise=0.05, seed=12)
    source = build_model(DEFAULT_MODEL, table)
    fast = build_model(FAST_MODEL, table, source=source, error_samples=0)
    # what the solver emits is the default model's flux, to round-off
    assert fast.flux() == pytest.approx(source.flux(), rel=1e-12)
    assert fast.flux() == pytest.approx(integrate_sphere(fast, table, 0.1, 0.5), rel=1e-3)
    # preserve_flux: the table's flux, by the model's own quadrature and a finer independent one
    kept = build_model(DEFAULT_MODEL, table, preserve_flux=True)
    assert kept.flux() == pytest.approx(table.flux(), rel=1e-12)
    if kept.axial is None:
        assert integrate_sphere(kept, table) == pytest.approx(table.flux(), rel=1e-6)
    assert integrate_sphere(kept, table, 0.1, 0.5) == pytest.approx(table.flux(), rel=1e-4)
