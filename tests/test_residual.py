"""The ICP residual model's physical floor and its correction at run time: a sequence whose
depth is noisier than the map's model gets the model scaled by the factor its correct
alignments show, once the evidence agrees; anything else leaves it alone."""

from __future__ import annotations

import numpy as np
import pytest

from semantic.frontend.residual import (
    OnlineScale,
    OnlineScaleConfig,
    ResidualModel,
    SourceSampling,
)
from semantic.types import CameraIntrinsics, DepthNoise

NOISE = DepthNoise(0.0012, 0.0019)


def test_a_source_point_averages_its_block_or_a_frontal_voxel():
    sampling = SourceSampling.of(CameraIntrinsics(640, 480, 525.0, 525.0, 320, 240), 8, 0.05)
    # 5 cm at 1 m covers 26 x 26 pixels; beyond 3.3 m a voxel holds less than one 8 x 8 block.
    np.testing.assert_allclose(
        sampling.pixels(np.array([1.0, 2.0, 5.0])), [26.25**2, 13.125**2, 64]
    )


def test_the_floor_holds_a_model_that_claims_less_than_the_pixels_allow():
    sampling = SourceSampling(525.0, 8, 0.05)
    z = np.array([1.0, 2.0, 4.0])
    tiny = ResidualModel(NOISE, 1e-6, 0.0, sampling=sampling)
    np.testing.assert_allclose(tiny.sigma(z), NOISE.sigma(z) / np.sqrt(sampling.pixels(z)))
    large = ResidualModel(NOISE, 2.0, 0.004, sampling=sampling)
    np.testing.assert_allclose(large.sigma(z), large.fitted_sigma(z))  # above it: untouched
    bare = ResidualModel(NOISE, 1e-6)  # no sampling, no floor
    np.testing.assert_allclose(bare.sigma(z), 1e-3 * NOISE.sigma(z))


def test_a_scaled_model_is_that_many_times_wider_everywhere():
    model = ResidualModel(NOISE, 0.3, 0.002, 0.1, SourceSampling(525.0, 8, 0.05))
    z = np.linspace(0.5, 4.0, 8)
    wide = model.scaled(3.0)
    np.testing.assert_allclose(wide.sigma(z), 3.0 * model.sigma(z))
    np.testing.assert_allclose(wide.floor_sigma(z), 3.0 * model.floor_sigma(z))
    np.testing.assert_allclose(wide.shared_sigma(z), 3.0 * model.shared_sigma(z))


def test_consistent_factors_rescale_once_they_are_enough():
    online = OnlineScale(OnlineScaleConfig(frames=5, window=10.0, spread=1.5))
    factors = [3.1, 3.4, 2.9, 3.3]
    assert all(online.observe(10.0 + k, f) is None for k, f in enumerate(factors))
    assert online.factor == 1.0 and online.rescale is None
    step = online.observe(14.0, 3.2)
    assert step == pytest.approx(3.2)  # the median
    assert online.rescale is not None and online.rescale.frames == 5
    assert online.factor == pytest.approx(3.2) and online.rescale.timestamp == 14.0
    # A second set after the first multiplies it.
    for k in range(4):
        assert online.observe(20.0 + k, 2.2) is None
    assert online.observe(24.0, 2.2) == pytest.approx(2.2)
    assert online.factor == pytest.approx(3.2 * 2.2)


@pytest.mark.parametrize(
    "times, factors",
    [
        ([0, 1, 2, 3, 4], [2.5, 6.0, 2.6, 5.5, 3.0]),  # factors that disagree: not the model
        ([0, 4, 8, 12, 16], [3.0] * 5),  # too sparse for the window
        ([0, 1, 2, 3, 4], [12.0] * 5),  # beyond any noise model's error
    ],
)
def test_evidence_that_does_not_agree_rescales_nothing(times, factors):
    online = OnlineScale(OnlineScaleConfig(frames=5, window=10.0))
    assert all(online.observe(float(t), f) is None for t, f in zip(times, factors, strict=True))
    assert online.factor == 1.0


def test_switched_off_it_never_rescales():
    online = OnlineScale(OnlineScaleConfig(enabled=False))
    assert all(online.observe(float(k), 3.0) is None for k in range(20))
