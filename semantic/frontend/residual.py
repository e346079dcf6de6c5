"""The point-to-plane residuals a correct ICP alignment leaves, as a model with a physical floor,
and its correction at run time when a sequence's depth proves noisier than the map's model.

A source point of ICP averages a block of depth pixels (and a frontal voxel may hold several
blocks): however the mapping run's views agree, white pixel noise cannot average below its
variance over the pixels that went in, so no fitted model may claim less. Correlated noise
averages less, and the target's own error only adds.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np
from pydantic import Field

from semantic.config import StrictModel
from semantic.types import CameraIntrinsics, DepthNoise


@dataclass(frozen=True)
class SourceSampling:
    """How many depth pixels one ICP source point averages at most: its ``stride`` x
    ``stride`` block, or every pixel of a frontal ``voxel`` when that covers more."""

    focal: float  # px
    stride: int  # px
    voxel: float  # m

    @classmethod
    def of(cls, camera: CameraIntrinsics, stride: int, voxel: float) -> SourceSampling:
        return cls(float(np.sqrt(camera.fx * camera.fy)), stride, voxel)

    def pixels(self, z: np.ndarray) -> np.ndarray:
        """(N,) pixels a source point at z-depths ``z`` (N,) (m) averages at most."""
        footprint = self.voxel * self.focal / np.maximum(np.asarray(z, dtype=np.float64), 1e-3)
        return np.maximum(float(self.stride**2), footprint**2)


@dataclass(frozen=True)
class ResidualModel:
    """Point-to-plane residual std a correct alignment leaves at each source point (m):
    the sensor's depth noise at the point's z-depth, scaled by ``depth_scale`` (the source
    points are block averages: white noise averages down, a structured-light sensor's
    correlated noise hardly does), and the target's own thickness (noise and pose errors of
    the clouds it was built from), independent; never below the sensor's noise averaged over
    the pixels behind the point (``sampling``; None: no floor). On top, an error all pairs
    within one ``IcpConfig.shared_cell`` cube share, std ``shared`` times the sensor's depth
    noise: the target's surface there off as a whole, since the few views that made it had
    errors alike over it. :func:`~semantic.frontend.icp.fit_residual_model` measures the
    three numbers."""

    depth: DepthNoise
    depth_scale: float = 1.0  # -
    target: float = 0.0  # m
    shared: float = 0.0  # -
    sampling: SourceSampling | None = None

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """(N,) std (m) for source points at z-depths ``z`` (N,) (m)."""
        return np.sqrt(np.maximum(self.fitted_sigma(z) ** 2, self.floor_sigma(z) ** 2))

    def fitted_sigma(self, z: np.ndarray) -> np.ndarray:
        """(N,) the std the fitted numbers alone give, before the floor (m)."""
        return np.sqrt(self.depth_scale * self.depth.sigma(z) ** 2 + self.target**2)

    def floor_sigma(self, z: np.ndarray) -> np.ndarray:
        """(N,) the least std physics allows: the pixel noise averaged over the pixels behind
        a source point (m); zeros without ``sampling``."""
        if self.sampling is None:
            return np.zeros(np.shape(z))
        return self.depth.sigma(z) / np.sqrt(self.sampling.pixels(z))

    def shared_sigma(self, z: np.ndarray) -> np.ndarray:
        """(N,) std (m) of the error shared within a cube, for points at z-depths ``z``."""
        return self.shared * self.depth.sigma(z)

    def scaled(self, factor: float) -> ResidualModel:
        """The model with every std ``factor`` times larger (floor and shared part alike)."""
        depth = DepthNoise(self.depth.base * factor, self.depth.quadratic * factor)
        return replace(self, depth=depth, target=self.target * factor)


class OnlineScaleConfig(StrictModel):
    enabled: bool = Field(
        True,
        description="when ICP keeps rejecting consistent semantic poses only for residuals "
        "a similar factor above the map's model, scale the model by that factor (the "
        "sequence's depth is noisier than the map's residuals said)",
    )
    frames: int = Field(5, ge=2, description="such frames needed to rescale (-)")
    window: float = Field(10.0, gt=0, description="they must fall within (s)")
    spread: float = Field(
        1.5, gt=1, description="their factors agree: the largest at most this times the smallest"
    )
    max_factor: float = Field(
        10.0, gt=1, description="a larger factor is no noise model's error: never rescaled (-)"
    )


@dataclass(frozen=True)
class Rescale:
    """The residual model scaled at run time: by ``factor``, from ``frames`` frames, the last
    at ``timestamp`` (s)."""

    timestamp: float
    factor: float  # cumulative, over every rescale so far
    frames: int


class OnlineScale:
    """Watches ICP results that the geometry accepts (converged, paired, agreeing with the
    semantic pose they started from) but the residual test rejects. When ``frames`` of them
    within ``window`` seconds exceed the model by factors that agree (within ``spread``),
    the model is too optimistic for this sequence, not the poses wrong: their median factor
    becomes the model's scale (:attr:`rescale`, cumulative over repeats)."""

    def __init__(self, cfg: OnlineScaleConfig) -> None:
        self.cfg = cfg
        self._recent: deque[tuple[float, float]] = deque()  # (timestamp, factor)
        self.rescale: Rescale | None = None

    @property
    def factor(self) -> float:
        return self.rescale.factor if self.rescale is not None else 1.0

    def observe(self, timestamp: float, factor: float) -> float | None:
        """One geometry-accepted result rejected by its residual ``factor`` (its residuals'
        robust std over the model's, above the acceptance threshold). Returns the factor to
        scale the model by when this one completes a consistent set, else None."""
        if not self.cfg.enabled or not np.isfinite(factor) or factor > self.cfg.max_factor:
            return None
        self._recent.append((timestamp, factor))
        while self._recent and timestamp - self._recent[0][0] > self.cfg.window:
            self._recent.popleft()
        if len(self._recent) < self.cfg.frames:
            return None
        factors = np.array([f for _, f in self._recent])
        if factors.max() > self.cfg.spread * factors.min():
            return None
        step = float(np.median(factors))
        if self.factor * step > self.cfg.max_factor:
            return None
        self.rescale = Rescale(timestamp, self.factor * step, len(factors))
        self._recent.clear()
        return step
