"""Known answers for `backends.common.lighting`: an unseen lighting carried to a render by
matching the appearance image to the training image of the same content."""
import numpy as np
import pytest

from backends.common.lighting import Lighting
from ugna.metrics import psnr

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


def _scenes(n=6, seed=0):
    """n training images of different content (smooth random patterns), [48, 64, 3] uint8."""
    import cv2

    rng = np.random.default_rng(seed)
    return [cv2.resize(rng.integers(40, 200, (6, 8, 3), dtype=np.uint8), (64, 48),
                       interpolation=cv2.INTER_CUBIC) for _ in range(n)]


def _relit(image, gain, offset):
    return np.clip(image.astype(np.float32) * gain + offset, 0, 255).round().astype(np.uint8)


def test_the_same_content_under_another_lighting_is_matched_and_its_lighting_carried():
    """Image 3 under a new lighting (other gain and offset per channel) matches training image 3,
    and training image 3 moved by `transfer` is close to the relit image; a render of that
    content is moved the same way."""
    train = _scenes()
    light = Lighting.of(train)
    gain, offset = np.array([0.7, 0.9, 1.25]), np.array([20.0, -5.0, 10.0])
    relit = _relit(train[3], gain, offset)
    assert light.match(relit) == 3
    assert psnr(light.transfer(train[3], relit), relit) > 35.0
    assert psnr(train[3], relit) < 25.0
    # the lighting goes wrong when the match is wrong (shuffled statistics: another frame's)
    wrong = Lighting(light.thumbnails, light.stats[[1, 2, 3, 4, 5, 0]])
    assert psnr(wrong.transfer(train[3], relit), relit) < psnr(light.transfer(train[3], relit), relit) - 5


def test_a_training_image_itself_changes_nothing():
    train = _scenes()
    light = Lighting.of(train)
    for i, im in enumerate(train):
        assert light.match(im) == i
        assert np.abs(light.transfer(im, im).astype(int) - im).max() <= 1
