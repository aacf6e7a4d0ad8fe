"""Lightmap images: push-pull gutters, EXR round trip with metadata, bilinear lookup, V flip."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest

from radiosity.lightmap import (fill_gutters, read_lightmap, sample_lightmap, texel_centre_uv,
                                uv_to_texel, write_lightmap)


def chart_image(h=40, w=56, seed=0):
    rng = np.random.default_rng(seed)
    img = rng.uniform(10, 500, (h, w)).astype(np.float32)
    valid = np.zeros((h, w), bool)
    valid[3:15, 4:20] = True
    valid[20:37, 30:50] = True
    return img, valid


def test_fill_gutters_keeps_valid_and_fills_holes_smoothly():
    img, valid = chart_image()
    out = fill_gutters(img, valid)
    assert out.dtype == np.float32 and out.shape == img.shape
    np.testing.assert_array_equal(out[valid], img[valid])
    assert np.all(np.isfinite(out))
    # filled values are weighted averages of valid ones: inside their range
    assert out[~valid].min() >= img[valid].min() - 1e-3
    assert out[~valid].max() <= img[valid].max() + 1e-3
    # a gutter texel beside a chart takes a value close to its neighbours (no black bleed)
    assert out[2, 10] > 0.5 * img[3, 4:20].min()
    assert np.all(fill_gutters(img, np.zeros_like(valid)) == 0)
    with pytest.raises(ValueError, match="shape"):
        fill_gutters(img, valid[:-1])


def test_write_read_roundtrip_metadata_atomic_deterministic(tmp_path):
    img, valid = chart_image()
    img[valid] *= 1000.0  # beyond the half range: stored as float32
    path = tmp_path / "maps" / "World_Floor.illuminance.exr"
    write_lightmap(path, img, valid, prim="/World/Floor", uv_set="lightmapUV",
                   metadata={"texelSize": 0.05, "rays": 1234, "gonio:seed": 7})
    assert sorted(os.listdir(path.parent)) == [path.name]  # no temporary left behind
    lm = read_lightmap(path)
    np.testing.assert_array_equal(lm.image[valid], img[valid])
    np.testing.assert_array_equal(lm.valid, valid)
    assert lm.metadata["gonio:quantity"] == "illuminance"
    assert lm.metadata["gonio:units"] == "lux"
    assert lm.metadata["gonio:uvSet"] == "lightmapUV"
    assert lm.metadata["gonio:prim"] == "/World/Floor"
    assert lm.metadata["gonio:texelSize"] == pytest.approx(0.05)
    assert lm.metadata["gonio:rays"] == 1234 and lm.metadata["gonio:seed"] == 7
    import OpenImageIO as oiio
    spec = oiio.ImageBuf(str(path)).spec()
    assert spec.format == oiio.FLOAT and spec.get_string_attribute("compression") == "zip"
    assert list(spec.channelnames) == ["R", "G", "B", "A"]
    # same input, same bytes (OIIO's DateTime stamp is fixed)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    write_lightmap(path, img, valid, prim="/World/Floor", uv_set="lightmapUV",
                   metadata={"texelSize": 0.05, "rays": 1234, "gonio:seed": 7})
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest


def test_failed_write_leaves_previous_file_and_no_temporary(tmp_path):
    img, valid = chart_image()
    path = tmp_path / "a.exr"
    write_lightmap(path, img, valid)
    before = path.read_bytes()
    bad = img.copy()
    bad[valid.nonzero()[0][0], valid.nonzero()[1][0]] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        write_lightmap(path, bad, valid)
    with pytest.raises(ValueError, match="2-D"):
        write_lightmap(path, np.zeros((0, 4)))
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["a.exr"]


def test_uv_convention_v_flip():
    """UV (0, 0) is the lower-left corner: v near 1 reads the top row (row 0)."""
    h, w = 8, 5
    img = np.zeros((h, w), np.float32)
    img[0, :] = 1.0       # top row
    img[h - 1, 0] = 7.0   # bottom-left texel
    assert sample_lightmap(img, [[0.5, 1 - 0.5 / h]])[0] == pytest.approx(1.0)
    assert sample_lightmap(img, [[0.5 / w, 0.5 / h]])[0] == pytest.approx(7.0)
    row, col = uv_to_texel(np.array([[0.01, 0.01], [0.99, 0.99]]), w, h)
    assert row.tolist() == [h - 1, 0] and col.tolist() == [0, w - 1]
    rr, cc = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    uv = texel_centre_uv(rr.ravel(), cc.ravel(), w, h)
    r2, c2 = uv_to_texel(uv, w, h)
    np.testing.assert_array_equal(r2, rr.ravel())
    np.testing.assert_array_equal(c2, cc.ravel())


def test_bilinear_is_exact_for_linear_fields_and_hits_texel_centres():
    h, w = 16, 24
    rng = np.random.default_rng(1)
    rr, cc = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    uv_c = texel_centre_uv(rr.ravel(), cc.ravel(), w, h)
    f = lambda uv: 3.0 + 40.0 * uv[:, 0] - 25.0 * uv[:, 1]  # noqa: E731
    img = f(uv_c).reshape(h, w)
    np.testing.assert_allclose(sample_lightmap(img, uv_c), img.ravel(), rtol=1e-12)
    # interior points (between texel centres): exact for a linear field
    uv = np.column_stack([rng.uniform(0.5 / w, 1 - 0.5 / w, 500), rng.uniform(0.5 / h, 1 - 0.5 / h, 500)])
    np.testing.assert_allclose(sample_lightmap(img, uv), f(uv), rtol=1e-12)
    # outside the centre lattice: clamp to edge
    assert sample_lightmap(img, [[0.0, 0.0]])[0] == pytest.approx(img[h - 1, 0])
