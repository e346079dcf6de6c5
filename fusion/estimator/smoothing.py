"""iSAM2's smoothed output: every frame hangs off its keyframe, whose pose is kept as the last
window holding it estimated it (later keyframes' data refines it); a frame whose keyframe's
window failed keeps its online pose."""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from fusion.estimator.factors import body_to_camera_pose


@dataclass(frozen=True)
class _FrameLink:
    """A frame's online body pose and where it hangs off its keyframe."""

    t: float
    key: tuple[int, int]  # (epoch, keyframe index): indices restart with each initialisation
    T_kf_body: np.ndarray  # (4, 4) the frame's body pose in the keyframe's body frame
    T_world_body: np.ndarray  # (4, 4) online estimate


@dataclass
class SmoothedTrack:
    """The keyframe poses kept so far and every frame's link to its keyframe."""

    _keyframes: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)  # (4, 4) each
    _links: list[_FrameLink] = field(default_factory=list)

    def link(
        self, t: float, key: tuple[int, int], T_kf_body: np.ndarray, T_world_body: np.ndarray
    ) -> None:
        """A frame at ``t``, its body pose ``T_kf_body`` (4, 4) in keyframe ``key``'s and its
        online ``T_world_body`` (4, 4)."""
        self._links.append(_FrameLink(t, key, T_kf_body, T_world_body))

    def keep(self, epoch: int, values: gtsam.Values, first: int, last: int) -> None:
        """Keyframes ``first`` to ``last`` of ``epoch`` as ``values`` hold them."""
        for k in range(first, last + 1):
            if values.exists(X(k)):
                self._keyframes[(epoch, k)] = values.atPose3(X(k)).matrix()

    def trajectory(self, T_body_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Times (N,) and camera poses (N, 4, 4) of every frame linked."""
        t = np.array([link.t for link in self._links])
        poses = np.empty((len(self._links), 4, 4))
        for n, link in enumerate(self._links):
            T_kf = self._keyframes.get(link.key)
            T_wb = link.T_world_body if T_kf is None else T_kf @ link.T_kf_body
            poses[n] = body_to_camera_pose(T_wb, T_body_camera)
        return t, poses
