import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from ugna.metrics import psnr, ssim

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


@pytest.fixture
def pair():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    noise = rng.normal(0, 20, a.shape)
    b = np.clip(a + noise, 0, 255).astype(np.uint8)
    return a, b


def test_psnr_matches_scikit_image(pair):
    a, b = pair
    assert psnr(a, b) == pytest.approx(peak_signal_noise_ratio(a, b, data_range=255), abs=1e-9)
    assert psnr(a, a) == float("inf")


def test_ssim_matches_scikit_image(pair):
    a, b = pair
    ref = structural_similarity(a, b, channel_axis=-1, gaussian_weights=True, sigma=1.5,
                                use_sample_covariance=False, data_range=255)
    assert ssim(a, b) == pytest.approx(ref, abs=1e-6)
    assert ssim(a, a) == pytest.approx(1.0)
    assert ssim(a, 255 - a) < 0  # anti-correlated structure
    assert ssim(a, b) < ssim(a, np.clip(a.astype(int) + 3, 0, 255).astype(np.uint8))
