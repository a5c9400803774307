"""Training lowers the loss on a fixed seed, and resumes exactly."""

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="scene matching needs the vision extra: pip install 'navtrade[vision]'")
pytest.importorskip("cv2", reason="scene matching needs the vision extra: pip install 'navtrade[vision]'")

from navtrade.scenematch import data  # noqa: E402
from navtrade.scenematch.train import TrainConfig, train  # noqa: E402


def micro_config(iterations: int, **kw) -> TrainConfig:
    # the 64 px "micro" network on translation-only warps: learns within a few hundred steps
    return TrainConfig(model="micro", iterations=iterations, batch=8, lr=3e-3, warmup=20, curriculum=0.0,
                       eval_every=0, checkpoint_every=10, threads=1, seed=3,
                       warp=data.WarpRanges(rotation_deg=0, scale=0, aspect=0, shear=0, translation_px=6),
                       radiometric=data.RadiometricRanges(band_swap_p=0.0), **kw)


def test_a_few_hundred_steps_lower_the_loss(tmp_path: Path):
    train(micro_config(300), tmp_path / "m.pt", progress=False, manifest_pairs=8)
    ck = torch.load(tmp_path / "m.pt", weights_only=False)
    loss = np.array([h["loss_px"] for h in ck["history"]])  # mean per 10 steps
    assert ck["iteration"] == 300 and len(loss) == 30
    first, last = loss[:3].mean(), loss[-3:].mean()
    # measured: about 4.8 px -> 2.7 px; identity on these warps is about 4.8 px. Require a 20 % drop.
    assert last < 0.8 * first
    assert (tmp_path / "m.manifest.json").exists()


def test_resume_gives_the_same_weights(tmp_path: Path):
    train(micro_config(20), tmp_path / "a.pt", progress=False, manifest_pairs=4)
    train(micro_config(20), tmp_path / "b.pt", progress=False, stop_after=10, manifest_pairs=4)  # a cut-off
    assert torch.load(tmp_path / "b.pt", weights_only=False)["iteration"] == 10
    train(micro_config(20), tmp_path / "b.pt", resume=True, progress=False, manifest_pairs=4)
    a = torch.load(tmp_path / "a.pt", weights_only=False)
    b = torch.load(tmp_path / "b.pt", weights_only=False)
    assert b["iteration"] == 20 and [h["iteration"] for h in b["history"]] == [10, 20]
    # batch k comes from default_rng([seed, k]) and the optimizer state is restored, so the
    # resumed run ends where the uninterrupted one does (1e-5: float32 summation order)
    for k, v in a["state_dict"].items():
        assert torch.allclose(v.float(), b["state_dict"][k].float(), atol=1e-5), k
