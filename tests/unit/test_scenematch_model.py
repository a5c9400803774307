"""SE-ResNeXt matcher: shapes, parameter counts, correlation, identity start."""

import dataclasses

import pytest

torch = pytest.importorskip("torch", reason="scene matching needs the vision extra: pip install 'navtrade[vision]'")

from navtrade.scenematch.model import (  # noqa: E402
    CONFIGS, SEResNeXt, build, count_parameters, feature_correlation,
)


def test_tiny_shapes_and_parameter_count():
    torch.manual_seed(0)
    net = build("tiny").eval()
    S = net.cfg.image_size
    x = torch.rand(3, 1, S, S)
    f = net.features(x)
    assert f.shape == (3, 256, 16, 16)  # stride 8 at 128 px, 4 * 64 channels
    with torch.no_grad():
        theta = net(x, x)
    assert theta.shape == (3, 2, 3)
    # exact count of this architecture; a change here changes the shipped checkpoint's format
    assert count_parameters(net) == 318_230
    assert count_parameters(net.backbone) == 163_904


def test_untrained_net_predicts_identity():
    net = build("tiny").eval()
    x = torch.rand(2, 1, 128, 128)
    with torch.no_grad():
        theta = net(x, torch.rand(2, 1, 128, 128))
    eye = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert torch.allclose(theta, eye.expand(2, 2, 3), atol=0)  # FC starts at zero weight, identity bias


def test_seresnext101_matches_timm_parameter_count():
    # timm 1.0.31 seresnext101_32x4d (3 input channels, 4 stages, 1000-class FC) has 48,955,416
    # parameters (measured in the research notes as 48.96 M; the cut after layer3 as 30.78 M):
    # equal counts check the block layout (grouped 3x3, SE with bias, 1x1 downsample + BN).
    cfg = dataclasses.replace(CONFIGS["seresnext101_32x4d"], num_stages=4, in_chans=3)
    assert count_parameters(SEResNeXt(cfg)) + 2048 * 1000 + 1000 == 48_955_416
    cfg3 = dataclasses.replace(CONFIGS["seresnext101_32x4d"], in_chans=3)
    assert count_parameters(SEResNeXt(cfg3)) == 30_782_128


def test_seresnext101_one_forward_pass():
    torch.manual_seed(0)
    net = build("seresnext101_32x4d").eval()
    assert count_parameters(net) == 32_405_174  # 2-channel stem, layer3 cut, CNNGeometric head
    x = torch.rand(1, 1, 240, 240)
    with torch.no_grad():
        f = net.features(x)
        theta = net(x, x)
    assert f.shape == (1, 1024, 15, 15)  # stride 16 at 240 px: the paper's 15 x 15 correlation
    assert theta.shape == (1, 2, 3)


def test_feature_correlation_is_the_dot_product_of_positions():
    g = torch.Generator().manual_seed(1)
    a = torch.randn(2, 5, 3, 4, generator=g)
    b = torch.randn(2, 5, 3, 4, generator=g)
    c = feature_correlation(a, b)
    assert c.shape == (2, 12, 3, 4)
    # ref position i = (y=1, x=2) -> index 1 * 4 + 2; image position (y=2, x=3)
    expected = (a[:, :, 1, 2] * b[:, :, 2, 3]).sum(1)
    assert torch.allclose(c[:, 1 * 4 + 2, 2, 3], expected, atol=1e-5)
