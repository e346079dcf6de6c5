"""Detections recorded with a sequence, replayed frame by frame instead of running a network."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from semantic.types import Detection

# s; frame and detection times come from the same text, so they differ only by float
# rounding (an ulp is 2.4e-7 s at 1.3e9 s)
TIMESTAMP_TOLERANCE = 1e-6


class ReplayDetector:
    """Looks a frame's detections up by its timestamp; a frame without entries gets []."""

    def __init__(
        self,
        detections: Mapping[float, list[Detection]],
        class_names: list[str] | None = None,
        tolerance: float = TIMESTAMP_TOLERANCE,
        max_detections: int | None = None,
    ) -> None:
        """``max_detections``: boxes kept per frame at most, the best-scored, as a model's
        NMS keeps them (a frame of thousands would cost the matcher gigabytes);
        :attr:`capped` counts the frames cut and the most boxes one held."""
        self._times = np.array(sorted(detections), dtype=np.float64)
        self._lists = [list(detections[t]) for t in sorted(detections)]
        self.capped = (0, 0)
        if max_detections is not None:
            over = [len(dets) for dets in self._lists if len(dets) > max_detections]
            self.capped = (len(over), max(over, default=0))
            self._lists = [
                sorted(dets, key=lambda d: -d.score)[:max_detections]
                if len(dets) > max_detections
                else dets
                for dets in self._lists
            ]
        self.tolerance = tolerance
        if class_names is None:
            class_names = sorted({d.class_name for dets in self._lists for d in dets})
        self.class_names = class_names

    def detect(self, color_bgr: np.ndarray, timestamp: float) -> list[Detection]:
        """The recorded detections nearest ``timestamp`` if within the tolerance (a new list)."""
        if self._times.size == 0:
            return []
        i = int(np.searchsorted(self._times, timestamp))
        # the nearest recorded time is one of the two neighbours of the insertion point
        j = min(
            (k for k in (i - 1, i) if 0 <= k < self._times.size),
            key=lambda k: abs(self._times[k] - timestamp),
        )
        if abs(self._times[j] - timestamp) > self.tolerance:
            return []
        return list(self._lists[j])
