"""The map's ICP residual model and the spread of ICP's poses from correct ones, measured on
mapping views held out from the keyframe clouds they are tested against (other viewpoints than
their own, as in flight)."""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from fusion.estimator.gating import pose_residual
from semantic.frontend.icp import (
    FitView,
    IcpConfig,
    ResidualFit,
    fit_residual_model,
    make_target,
    refine,
)
from semantic.frontend.residual import ResidualModel, SourceSampling
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import Calibration

# The run is cut into this many blocks of time, alternately in two folds; a view from the
# middle half of a block is measured against the clouds of the other fold's keyframes only,
# at least a quarter block away in time.
FIT_BLOCKS = 6
CHECK_VIEWS = 30  # held-out views wanted (half the frames picked for it fall in a middle half)
# fewer views aligned from their known poses say too little of the spread: none is measured
SPREAD_MIN_VIEWS = 8


def fit_map_residuals(
    smap: SemanticMap,
    keyframe_times: list[float],
    views: list[tuple[float, np.ndarray, np.ndarray]],
    calibration: Calibration,
    cfg: IcpConfig,
) -> tuple[ResidualFit, FixSpread, dict]:
    """The residual model of ``smap``'s clouds from ``views`` (time, T_world_camera (4, 4),
    camera points (N, 3)), held out when the run's folds allow, else against all clouds; the
    fixes' spread on the same views; and the record of how both were measured, for the map's
    header."""
    sampling = SourceSampling.of(calibration.camera, cfg.pixel_stride, cfg.voxel_size)
    noise = calibration.depth_noise
    fit_views, held_out = held_out_views(smap, keyframe_times, views, cfg)
    fit = fit_residual_model(fit_views, noise, sampling, cfg)
    if not fit.pairs and held_out:  # the other fold never saw what the views see
        fit_views, held_out = held_out_views(smap, keyframe_times, views, cfg, folds=False)
        fit = fit_residual_model(fit_views, noise, sampling, cfg)
    spread = fix_spread(fit_views, fit.model, cfg)
    record = {
        "fix_spread_views": spread.views,
        "views": fit.views,
        "pairs": fit.pairs,
        "held_out": held_out,
        "depth_noise": [noise.base, noise.quadratic],
        "focal_px": sampling.focal,
        "pixel_stride": sampling.stride,
        "voxel_size": sampling.voxel,
    }
    return fit, spread, record


@dataclass(frozen=True)
class FixSpread:
    """Per-axis rms offsets of ICP from known poses (zero: too few views to measure)."""

    rotation_deg: float
    position_m: float
    views: int  # aligned from their known poses


def fix_spread(views: list[FitView], model: ResidualModel, cfg: IcpConfig) -> FixSpread:
    """Where ICP lands from each view's known pose against its target, with the map's
    residual ``model``: the per-axis rms about zero (bias included) of the rotation (deg) and
    position (m) offsets of those it accepts, over all three axes alike. It is the error a
    fix from a correct start makes, its own noise and the map's inconsistency with the poses
    it was built at (misregistered keyframes, a clock offset, a rolling shutter) alike; zero
    when fewer than ``SPREAD_MIN_VIEWS`` were aligned. Views not held out (a run whose
    folds saw too little) give a smaller spread than flight will."""
    offsets = []
    for view in views:
        start = view.T_world_camera
        icp = refine(np.asarray(view.points, dtype=np.float64), view.target, start, model, cfg)
        if icp.accepted:
            offsets.append(pose_residual(start, icp.T))
    if len(offsets) < SPREAD_MIN_VIEWS:
        return FixSpread(0.0, 0.0, len(offsets))
    xi = np.array(offsets)
    return FixSpread(
        float(np.rad2deg(np.sqrt(np.mean(xi[:, :3] ** 2)))),
        float(np.sqrt(np.mean(xi[:, 3:] ** 2))),
        len(offsets),
    )


def held_out_views(
    smap: SemanticMap,
    keyframe_times: list[float],
    views: list[tuple[float, np.ndarray, np.ndarray]],
    cfg: IcpConfig,
    folds: bool = True,
) -> tuple[list[FitView], bool]:
    """The residual fit's views (time, T_world_camera, camera points), each with the target it
    is measured against, and whether those are held out. With ``folds``, the run is cut into
    ``FIT_BLOCKS`` blocks of time, alternately in two folds, and a view from the middle half of
    a block is paired with the other fold's keyframe clouds (a fold with too small a cloud
    gives none); without, every view is paired with all of them."""
    clouds = [smap.cloud_points[a:b] for a, b in pairwise(smap.cloud_offsets)]
    if not folds:
        target = make_target(smap.cloud_points, cfg)
        return [FitView(target, T, p) for _, T, p in views], False
    t = np.array(keyframe_times + [v[0] for v in views])
    start, length = float(t.min()), max(float(np.ptp(t)), 1e-9) / FIT_BLOCKS

    def block(time: float) -> tuple[int, float]:
        position = (time - start) / length
        k = min(int(position), FIT_BLOCKS - 1)
        return k, position - k

    targets = []
    for fold in (0, 1):
        points = [
            c for c, tk in zip(clouds, keyframe_times, strict=True) if block(tk)[0] % 2 == fold
        ]
        try:
            targets.append(make_target(np.concatenate(points), cfg) if points else None)
        except ValueError:  # fewer voxels than a target needs
            targets.append(None)
    out = []
    for time, T, points in views:
        k, phase = block(time)
        target = targets[1 - k % 2]
        if target is not None and 0.25 <= phase <= 0.75:
            out.append(FitView(target, T, points))
    return out, True
