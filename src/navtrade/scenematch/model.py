"""The affine-regression matcher: SE-ResNeXt features, correlation, regression head.

Architecture (paper section 2.1.4; CNNGeometric, Rocco et al. 2017; Park et al. 2020)::

    ref, img (B, 1, S, S) --> preprocess (standardized intensity + gradient magnitude, 2 ch)
        --> SE-ResNeXt backbone, shared weights, cut after ``num_stages`` stages --> f_ref, f_img
        --> L2-normalize over channels --> correlation by batched matmul
            C[b, i, y, x] = <f_ref[b, :, i], f_img[b, :, y, x]>     (i indexes ref positions)
        --> ReLU + L2-normalize over i --> regression head (convs, FC) --> theta (B, 2, 3)

``theta`` maps a normalized real-time image coordinate to the reference coordinate
(``affine_grid`` convention). The FC layer starts at zero weights and identity bias, so an
untrained net predicts the identity.

The SE-ResNeXt blocks are written here (timm cannot be imported beside this torch build):
bottleneck 1x1 -> grouped 3x3 (``cardinality`` groups of ``base_width`` channels per 64 planes)
-> 1x1 (x4 expansion), squeeze-and-excitation on the residual branch, as in timm's
``seresnext101_32x4d`` (Hu et al. 2018; Xie et al. 2017).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class MatcherConfig:
    """Network hyper-parameters (all sizes in px or channels)."""

    name: str
    image_size: int  # S: side of both input images, px
    layers: tuple[int, ...]  # bottleneck blocks per stage (only the first ``num_stages`` are built)
    planes: tuple[int, ...]  # bottleneck planes per stage; block output = 4 * planes
    cardinality: int  # groups of the 3x3 convolution
    base_width: int  # channels per group per 64 planes
    stem_width: int
    stem_kernel: int
    num_stages: int  # backbone cut: stride 4 * 2**(num_stages - 1)
    se_reduction: int = 16
    in_chans: int = 2
    head: str = "light"  # "light" (1x1 reduction + strided 3x3) or "cnngeometric" (7x7, 5x5)
    head_width: int = 128

    @property
    def feature_size(self) -> int:
        return self.image_size // (4 * 2 ** (self.num_stages - 1))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "MatcherConfig":
        d = dict(d)
        for k in ("layers", "planes"):
            d[k] = tuple(d[k])
        return cls(**d)


CONFIGS: dict[str, MatcherConfig] = {
    # The paper's backbone: timm seresnext101_32x4d layer sizes, cut after layer3 (stride 16) at
    # 240 px -> 15 x 15 features, 1024 channels; CNNGeometric head on the 225-channel correlation.
    "seresnext101_32x4d": MatcherConfig(
        name="seresnext101_32x4d", image_size=240, layers=(3, 4, 23, 3), planes=(64, 128, 256, 512),
        cardinality=32, base_width=4, stem_width=64, stem_kernel=7, num_stages=3,
        head="cnngeometric", head_width=128,
    ),
    # CPU configuration: same block type, 2 + 2 blocks, cut after stage 2 (stride 8) at 128 px
    # -> 16 x 16 features; light head (a 1x1 conv reduces the 256 correlation channels).
    "tiny": MatcherConfig(
        name="tiny", image_size=128, layers=(2, 2), planes=(32, 64), cardinality=8, base_width=8,
        stem_width=24, stem_kernel=5, num_stages=2, se_reduction=8, head="light", head_width=96,
    ),
    # Tests only: trains a few hundred steps in seconds (64 px, 8 x 8 features).
    "micro": MatcherConfig(
        name="micro", image_size=64, layers=(1, 1), planes=(8, 16), cardinality=4, base_width=16,
        stem_width=8, stem_kernel=3, num_stages=2, se_reduction=4, head="light", head_width=32,
    ),
}


class SqueezeExcite(nn.Module):
    """Channel attention: global average pool -> FC -> ReLU -> FC -> sigmoid -> scale."""

    def __init__(self, channels: int, reduction: int) -> None:
        super().__init__()
        hidden = max(channels // reduction, 4)
        self.fc1 = nn.Conv2d(channels, hidden, 1)
        self.fc2 = nn.Conv2d(hidden, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = x.mean((2, 3), keepdim=True)
        return x * torch.sigmoid(self.fc2(F.relu(self.fc1(s), inplace=True)))


class SEResNeXtBottleneck(nn.Module):
    """ResNeXt bottleneck (grouped 3x3) with squeeze-and-excitation; expansion 4."""

    expansion = 4

    def __init__(self, in_ch: int, planes: int, cardinality: int, base_width: int, stride: int,
                 se_reduction: int) -> None:
        super().__init__()
        width = (planes * base_width // 64) * cardinality
        out_ch = planes * self.expansion
        self.conv1 = nn.Conv2d(in_ch, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride=stride, padding=1, groups=cardinality, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, out_ch, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_ch)
        self.se = SqueezeExcite(out_ch, se_reduction)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False), nn.BatchNorm2d(out_ch)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = F.relu(self.bn2(self.conv2(y)), inplace=True)
        y = self.se(self.bn3(self.conv3(y)))
        return F.relu(y + shortcut, inplace=True)


class SEResNeXt(nn.Module):
    """SE-ResNeXt feature extractor: stem (conv, BN, ReLU, max-pool: stride 4) + stages."""

    def __init__(self, cfg: MatcherConfig) -> None:
        super().__init__()
        k = cfg.stem_kernel
        self.stem = nn.Sequential(
            nn.Conv2d(cfg.in_chans, cfg.stem_width, k, stride=2, padding=k // 2, bias=False),
            nn.BatchNorm2d(cfg.stem_width),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, stride=2, padding=1),
        )
        stages = []
        in_ch = cfg.stem_width
        for i in range(cfg.num_stages):
            blocks = []
            for j in range(cfg.layers[i]):
                stride = 2 if (i > 0 and j == 0) else 1
                blocks.append(SEResNeXtBottleneck(in_ch, cfg.planes[i], cfg.cardinality, cfg.base_width,
                                                  stride, cfg.se_reduction))
                in_ch = cfg.planes[i] * SEResNeXtBottleneck.expansion
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.Sequential(*stages)
        self.out_channels = in_ch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))


def feature_correlation(f_ref: torch.Tensor, f_img: torch.Tensor) -> torch.Tensor:
    """Correlation volume by batched matrix multiplication.

    Parameters
    ----------
    f_ref, f_img : Tensor, shape (B, C, H, W)
        L2-normalized feature maps.

    Returns
    -------
    Tensor, shape (B, H*W, H, W)
        ``out[b, i, y, x] = sum_c f_ref[b, c, i] * f_img[b, c, y, x]``, ``i = y_ref * W + x_ref``.
    """
    b, c, h, w = f_ref.shape
    a = f_ref.reshape(b, c, h * w).transpose(1, 2)  # (B, HW_ref, C)
    m = torch.bmm(a, f_img.reshape(b, c, h * w))  # (B, HW_ref, HW_img)
    return m.reshape(b, h * w, h, w)


class RegressionHead(nn.Module):
    """Correlation volume -> 6 affine parameters (convolutions then a fully connected layer)."""

    def __init__(self, cfg: MatcherConfig) -> None:
        super().__init__()
        n = cfg.feature_size
        c_in = n * n
        wd = cfg.head_width
        if cfg.head == "cnngeometric":
            self.convs = nn.Sequential(
                nn.Conv2d(c_in, wd, 7), nn.BatchNorm2d(wd), nn.ReLU(inplace=True),
                nn.Conv2d(wd, wd // 2, 5), nn.BatchNorm2d(wd // 2), nn.ReLU(inplace=True),
            )
            out_n, out_c = n - 10, wd // 2
        elif cfg.head == "light":
            self.convs = nn.Sequential(
                nn.Conv2d(c_in, wd, 1), nn.BatchNorm2d(wd), nn.ReLU(inplace=True),
                nn.Conv2d(wd, wd, 3, stride=2, padding=1), nn.BatchNorm2d(wd), nn.ReLU(inplace=True),
                nn.Conv2d(wd, wd // 2, 3, stride=2, padding=1), nn.BatchNorm2d(wd // 2), nn.ReLU(inplace=True),
            )
            out_n, out_c = (n + 3) // 4, wd // 2
        else:
            raise ValueError(f"unknown head {cfg.head!r}")
        self.fc = nn.Linear(out_c * out_n * out_n, 6)
        nn.init.zeros_(self.fc.weight)
        with torch.no_grad():
            self.fc.bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]))

    def forward(self, corr: torch.Tensor) -> torch.Tensor:
        return self.fc(self.convs(corr).flatten(1)).view(-1, 2, 3)


_SOBEL = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]]) / 8.0


def preprocess(x: torch.Tensor) -> torch.Tensor:
    """(B, 1, S, S) intensities -> (B, 2, S, S): standardized intensity, standardized |gradient|.

    Per-image standardization removes gain and bias; the gradient magnitude does not change
    sign when a band inverts contrast (vegetation in red vs near infrared).
    """
    def std(v: torch.Tensor) -> torch.Tensor:
        m = v.mean((2, 3), keepdim=True)
        s = v.std((2, 3), keepdim=True)
        return (v - m) / (s + 1e-3)

    k = torch.stack([_SOBEL, _SOBEL.T]).unsqueeze(1).to(x)
    g = F.conv2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), k)
    mag = torch.sqrt((g**2).sum(1, keepdim=True) + 1e-8)
    return torch.cat([std(x), std(mag)], dim=1)


class AffineMatcherNet(nn.Module):
    """The full network: ``forward(ref, img) -> theta`` (normalized, shape (B, 2, 3))."""

    def __init__(self, cfg: MatcherConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = SEResNeXt(cfg)
        self.head = RegressionHead(cfg)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.backbone(preprocess(x)), dim=1)

    def forward(self, ref: torch.Tensor, img: torch.Tensor) -> torch.Tensor:
        b = ref.shape[0]
        f = self.features(torch.cat([ref, img], dim=0))  # one pass for both: shared weights
        corr = feature_correlation(f[:b], f[b:])
        corr = F.normalize(F.relu(corr), dim=1)
        return self.head(corr)


def build(name_or_cfg: str | MatcherConfig) -> AffineMatcherNet:
    cfg = CONFIGS[name_or_cfg] if isinstance(name_or_cfg, str) else name_or_cfg
    return AffineMatcherNet(cfg)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
