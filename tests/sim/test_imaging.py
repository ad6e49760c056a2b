"""The image-space pieces of domain randomisation, on synthetic arrays."""

import numpy as np
import pytest

from qfaap.sim import imaging


def _grid(n=64, step=0.001):
    ys, xs = np.mgrid[0:n, 0:n] * step
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def test_value_noise_is_smooth_bounded_and_seeded():
    pts = _grid()
    a = imaging.value_noise(pts, 0.01, np.random.default_rng(1))
    b = imaging.value_noise(pts, 0.01, np.random.default_rng(1))
    c = imaging.value_noise(pts, 0.01, np.random.default_rng(2))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert a.min() >= 0.0 and a.max() <= 1.0 and a.std() > 0.05
    img = a.reshape(64, 64)
    # 1 mm apart on a 10 mm lattice: neighbours are close, far points are not
    assert np.abs(np.diff(img, axis=1)).mean() < 0.25 * np.abs(img[:, 40:] - img[:, :24]).mean()


def test_value_noise_works_in_3d_and_on_no_points():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 0.05, size=(500, 3))
    v = imaging.value_noise(pts, 0.01, rng)
    assert v.shape == (500,) and 0 <= v.min() <= v.max() <= 1
    assert imaging.value_noise(np.zeros((0, 2)), 0.01, rng).shape == (0,)


@pytest.mark.parametrize("kind", imaging.TEXTURES)
def test_every_texture_is_a_varied_pattern_within_minus_one_and_one(kind):
    p = imaging.texture(kind, _grid(), 0.005, np.random.default_rng(3))
    assert p.shape == (64 * 64,) and p.min() >= -1.0 and p.max() <= 1.0
    assert p.std() > 0.05
    q = imaging.texture(kind, _grid(), 0.005, np.random.default_rng(4))
    assert not np.allclose(p, q)


def test_speckle_covers_the_asked_share():
    p = imaging.speckle(_grid(128), 0.01, np.random.default_rng(5), density=0.2)
    assert abs(float((p != 0).mean()) - 0.2) < 0.01


def test_unknown_texture_is_named():
    with pytest.raises(ValueError, match="marble"):
        imaging.texture("marble", _grid(), 0.01, np.random.default_rng(0))


def test_modulate_changes_only_the_masked_pixels():
    rgb = np.full((4, 5, 3), 100.0, np.float32)
    mask = np.zeros((4, 5), bool)
    mask[1, 1:4] = True
    out = imaging.modulate(rgb, mask, np.array([1.0, 0.0, -1.0]), 0.2)
    np.testing.assert_allclose(out[1, 1:4, 0], [120.0, 100.0, 80.0])
    np.testing.assert_array_equal(out[~mask], rgb[~mask])
    assert rgb[1, 1, 0] == 100.0     # the input is untouched


def test_color_jitter_identity_and_each_factor():
    rng = np.random.default_rng(0)
    rgb = rng.uniform(20, 230, size=(8, 8, 3)).astype(np.float32)
    np.testing.assert_allclose(imaging.color_jitter(rgb), rgb, atol=1e-3)
    np.testing.assert_allclose(imaging.color_jitter(rgb, brightness=1.2), 1.2 * rgb, rtol=1e-5)
    grey = imaging.color_jitter(rgb, saturation=0.0)
    np.testing.assert_allclose(grey[..., 0], grey[..., 2], atol=1e-3)
    flat = imaging.color_jitter(rgb, contrast=0.0)
    assert float(flat.std()) < 1e-3
    luma = np.array([0.299, 0.587, 0.114], np.float32)
    turned = imaging.color_jitter(rgb, hue_deg=90.0)
    np.testing.assert_allclose(turned @ luma, rgb @ luma, atol=1e-2)      # a hue turn keeps the luma
    assert np.abs(turned - rgb).max() > 5
    np.testing.assert_allclose(imaging.color_jitter(rgb, hue_deg=360.0), rgb, atol=1e-2)


def test_blur_and_noise():
    rng = np.random.default_rng(1)
    img = rng.uniform(0, 255, size=(64, 64, 3)).astype(np.float32)
    np.testing.assert_array_equal(imaging.gaussian_blur(img, 0.0), img)
    b = imaging.gaussian_blur(img, 1.5)
    assert b.std() < 0.5 * img.std() and abs(float(b.mean() - img.mean())) < 1.0
    flat = np.full((200, 200, 3), 128.0, np.float32)
    n1 = imaging.rgb_noise(flat, 3.0, np.random.default_rng(7))
    n2 = imaging.rgb_noise(flat, 3.0, np.random.default_rng(7))
    np.testing.assert_array_equal(n1, n2)
    assert abs(float((n1 - flat).std()) - 3.0) < 0.05
    u8 = imaging.to_uint8(np.array([[-3.0, 12.4, 300.0]]))
    assert u8.dtype == np.uint8 and u8.tolist() == [[0, 12, 255]]


@pytest.mark.parametrize("share", [0.0, 0.01, 0.05, 0.2])
def test_blob_holes_cover_exactly_the_asked_share(share):
    mask = imaging.blob_holes((96, 128), share, 6.0, np.random.default_rng(2))
    assert mask.sum() == round(share * 96 * 128)


def test_blob_holes_are_blobs_not_salt():
    import cv2

    small = imaging.blob_holes((128, 128), 0.05, 1.0, np.random.default_rng(3))
    big = imaging.blob_holes((128, 128), 0.05, 12.0, np.random.default_rng(3))
    n_small = cv2.connectedComponents(small.astype(np.uint8))[0]
    n_big = cv2.connectedComponents(big.astype(np.uint8))[0]
    assert n_big * 4 < n_small


def _box_scene():
    """A table at 0.65 m with a 20 x 20 px box 5 cm nearer at rows/cols 20-39."""
    depth = np.full((60, 60), 0.65, np.float32)
    depth[20:40, 20:40] = 0.60
    return depth


def test_edge_dropout_is_one_sided_on_the_background_within_the_width():
    depth = _box_scene()
    holes = imaging.edge_dropout(depth, 0.01, 3, 1.0, np.random.default_rng(0), side=1)
    expect = np.zeros_like(holes)
    expect[20:40, 17:20] = True          # the 3 columns left of the box, none on the box, none elsewhere
    np.testing.assert_array_equal(holes, expect)
    left = imaging.edge_dropout(depth, 0.01, 2, 1.0, np.random.default_rng(0), side=-1)
    assert left[20:40, 40:42].all() and left.sum() == 40
    some = imaging.edge_dropout(depth, 0.01, 3, 0.5, np.random.default_rng(0))
    assert 0 < some.sum() < holes.sum() and not (some & ~holes).any()
    assert not imaging.edge_dropout(depth, 0.01, 3, 0.0, np.random.default_rng(0)).any()
    assert not imaging.edge_dropout(depth, 0.1, 3, 1.0, np.random.default_rng(0)).any()   # 5 cm < 10 cm


def test_depth_noise_and_holes():
    depth = _box_scene()
    noisy = imaging.depth_noise(depth, 0.002, np.random.default_rng(4))
    assert abs(float((noisy - depth).std()) - 0.002) < 2e-4
    holes = np.zeros(depth.shape, bool)
    holes[0, :5] = True
    zero = imaging.punch_holes(depth, holes)
    assert (zero == 0).sum() == 5 and depth.min() > 0
    nan = imaging.punch_holes(depth, holes, np.nan)
    assert np.isnan(nan).sum() == 5


def test_shadow_darkens_only_the_receiver():
    rgb = np.full((10, 10, 3), 200.0, np.float32)
    uv = np.array([[c, r] for r in range(3, 6) for c in range(3, 6)], dtype=float)
    shadow = imaging.splat((10, 10), uv, close_px=0)
    assert shadow.sum() == 9 and shadow[3:6, 3:6].all()
    receiver = np.ones((10, 10), bool)
    receiver[4, 4] = False
    out = imaging.darken(rgb, shadow, receiver, 0.5, 0.0)
    assert out[3, 3, 0] == pytest.approx(100.0) and out[4, 4, 0] == 200.0 and out[8, 8, 0] == 200.0
