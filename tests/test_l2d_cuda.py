"""The CUDA path of L2D, run only where torch sees a CUDA device (none on the CPU machines CI uses, so these
are skipped there): a model fitted on the GPU learns the labels' order and scores as it does once loaded on
the CPU, and bfloat16 trains there where the GPU has it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.test_l2d_ensemble import CONFIG, DEMOS
from worker.l2d.encoder import bfloat16_is_fast
from worker.l2d.pipeline import L2D

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def _scores(model: L2D) -> np.ndarray:
    return np.array([s.score for s in model.score(DEMOS)])


def test_a_model_fitted_on_the_gpu_scores_the_same_once_loaded_on_the_cpu(tmp_path) -> None:
    model = L2D(CONFIG.replace(device="cuda")).fit(DEMOS)
    assert model.device.type == "cuda"
    assert all(next(m.encoder.parameters()).is_cuda for m in model.members)
    on_cpu = L2D.load(model.save(tmp_path), device="cpu")
    assert _scores(on_cpu) == pytest.approx(_scores(model), abs=1e-3)
    # it learned the order the labels give: the steady demos above the shaky ones
    by_label = {label: np.mean([s for s, d in zip(_scores(model), DEMOS) if d.label == label])
                for label in ("good", "bad")}
    assert by_label["good"] > by_label["bad"]


@pytest.mark.skipif(not torch.cuda.is_available() or not bfloat16_is_fast(torch.device("cuda")),
                    reason="needs a CUDA device with bfloat16")
def test_bfloat16_trains_on_the_gpu_and_scores_near_float32(tmp_path) -> None:
    exact = L2D(CONFIG.replace(device="cuda")).fit(DEMOS)
    fast = L2D(CONFIG.replace(device="cuda", precision="bfloat16")).fit(DEMOS)
    assert np.isfinite(_scores(fast)).all()
    loaded = L2D.load(fast.save(tmp_path), device="cuda")
    assert loaded.config.precision == "bfloat16"
    assert _scores(loaded) == pytest.approx(_scores(fast), abs=1e-3)
    assert np.corrcoef(_scores(fast), _scores(exact))[0, 1] > 0.5
