"""Crops, warps and held-out regions."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2", reason="scene matching needs the vision extra: pip install 'navtrade[vision]'")

from navtrade.scenematch import data  # noqa: E402


def test_train_and_test_regions_do_not_overlap():
    for tr in data.TRAIN_REGIONS:
        a = data.REGIONS[tr]
        for te in ("rgbn_test", "l8_test"):
            b = data.REGIONS[te]
            if a.scene != b.scene:
                continue  # different crops; l8_train and l8_test are disjoint windows of the scene
            assert a.x1 <= b.x0 or b.x1 <= a.x0 or a.y1 <= b.y0 or b.y1 <= a.y0


def test_landsat_windows_are_disjoint_in_the_source_scene():
    import json

    meta = json.loads((data.ASSETS / "scenes.json").read_text())
    (r0, c0), (h0, w0) = meta["l8_train"]["crop_rows_cols_in_source"], meta["l8_train"]["shape"]
    (r1, c1), (h1, w1) = meta["l8_test"]["crop_rows_cols_in_source"], meta["l8_test"]["shape"]
    assert c0 + w0 <= c1 or r0 + h0 <= r1 or c1 + w1 <= c0 or r1 + h1 <= r0


def test_pair_is_the_reference_seen_through_the_affine():
    p = data.sample_pairs("rgbn_test", 3, np.random.default_rng(0), bands=("red", "red"), radio=None)
    inner = np.s_[40:88, 40:88]  # away from reflected borders
    for k in range(3):
        back = cv2.warpAffine(p.ref[k], p.A[k], (128, 128), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        assert np.corrcoef(back[inner].ravel(), p.img[k][inner].ravel())[0, 1] > 0.999


def test_test_pairs_are_fixed_and_seeded():
    a, b = data.test_pairs("hard", 4), data.test_pairs("hard", 4)
    assert np.array_equal(a.img, b.img) and np.array_equal(a.A, b.A)
    assert a.bands[0] == ("gray", "nir")
    assert not np.array_equal(a.A, data.test_pairs("easy", 4).A)


def test_geotransform_of_rgbn():
    sc = data.load_scene("rgbn")
    assert sc.gsd_m == 5.0 and sc.epsg == 32618
    # centre of pixel (0, 0) is half a pixel inside the tiepoint corner (792988 E, 2050382 N)
    assert np.allclose(sc.pixel_to_en(np.array([[0.0, 0.0]])), [[792990.5, 2050379.5]])


def test_augmented_pair_keeps_the_true_affine():
    rng = np.random.default_rng(4)
    reg = data.REGIONS["rgbn_train"]
    inner = np.s_[40:88, 40:88]
    for _ in range(4):
        A = data.random_affine(rng, 128)
        view = data.random_view(rng, reg, 128)
        ref, img = data.make_pair(reg, (0, 0), A, "red", "red", 128, None, None, view)
        back = cv2.warpAffine(ref, A, (128, 128), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        # both are resampled (bilinear) once more than in the plain case: correlation > 0.97
        assert np.corrcoef(back[inner].ravel(), img[inner].ravel())[0, 1] > 0.97
