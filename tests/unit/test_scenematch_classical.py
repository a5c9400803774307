"""ORB and SIFT + RANSAC recover known synthetic warps."""

import numpy as np
import pytest

pytest.importorskip("cv2", reason="scene matching needs the vision extra: pip install 'navtrade[vision]'")

from navtrade.scenematch import data  # noqa: E402
from navtrade.scenematch.classical import ORBMatcher, SIFTMatcher  # noqa: E402
from navtrade.scenematch.geometry import grid_rmse_px  # noqa: E402

SUBPIXEL_PX = 1.0  # "sub-pixel": every pair under 1 px grid RMSE
MEDIAN_PX = 0.5  # measured medians on these pairs are about 0.1-0.15 px; 0.5 leaves a margin


@pytest.fixture(scope="module")
def pairs():
    # held-out region, same band, full warp range, no radiometric change
    return data.sample_pairs("rgbn_test", 6, np.random.default_rng(7), bands=("gray", "gray"), radio=None)


@pytest.mark.parametrize("matcher", [ORBMatcher(), SIFTMatcher()], ids=["orb", "sift"])
def test_recovers_known_warp_to_subpixel(matcher, pairs):
    errs = []
    for k in range(len(pairs)):
        A = matcher.estimate_affine(pairs.ref[k], pairs.img[k])
        assert A is not None and A.shape == (2, 3)
        errs.append(grid_rmse_px(A, pairs.A[k], 128))
    identity = [grid_rmse_px(np.eye(2, 3), a, 128) for a in pairs.A]
    assert min(identity) > 3.0  # the warps are not trivial
    assert max(errs) < SUBPIXEL_PX
    assert np.median(errs) < MEDIAN_PX


@pytest.mark.parametrize("matcher", [ORBMatcher(), SIFTMatcher()], ids=["orb", "sift"])
def test_no_estimate_on_featureless_image(matcher):
    flat = np.full((128, 128), 0.5, np.float32)
    assert matcher.estimate_affine(flat, flat) is None
