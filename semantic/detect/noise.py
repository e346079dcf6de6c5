"""Extra detector errors on top of any detector, for robustness sweeps: misses, spurious
boxes and corner jitter, seeded so that a sweep is repeatable."""

from __future__ import annotations

import numpy as np

from semantic.detect.base import Detector
from semantic.types import Detection


class NoisyDetector:
    """Wraps ``detector``: each box is dropped with ``miss_rate``, its corners move by
    ``box_jitter`` times its size (std), and Poisson(``false_positive_rate``) boxes of random
    classes, sizes and places are added per frame."""

    def __init__(
        self,
        detector: Detector,
        image_size: tuple[int, int],
        miss_rate: float = 0.0,
        false_positive_rate: float = 0.0,
        box_jitter: float = 0.0,
        seed: int = 0,
    ) -> None:
        if not 0 <= miss_rate <= 1 or false_positive_rate < 0 or box_jitter < 0:
            raise ValueError("miss_rate in [0, 1], false_positive_rate and box_jitter >= 0")
        self.detector = detector
        self.class_names = detector.class_names
        self.width, self.height = image_size
        self.miss_rate = miss_rate
        self.false_positive_rate = false_positive_rate
        self.box_jitter = box_jitter
        self.rng = np.random.default_rng(seed)

    def detect(self, color_bgr: np.ndarray, timestamp: float) -> list[Detection]:
        out = []
        for d in self.detector.detect(color_bgr, timestamp):
            if self.rng.random() < self.miss_rate:
                continue
            size = np.array([d.box[2] - d.box[0], d.box[3] - d.box[1]] * 2)
            out.append(Detection(d.class_name, d.score, self._clip(d.box + self._jitter(size))))
        for _ in range(self.rng.poisson(self.false_positive_rate)):
            w, h = (
                self.rng.uniform(0.05, 0.4) * self.width,
                self.rng.uniform(0.05, 0.4) * self.height,
            )
            x, y = self.rng.uniform(0, self.width - w), self.rng.uniform(0, self.height - h)
            name = self.class_names[self.rng.integers(len(self.class_names))]
            out.append(
                Detection(name, float(self.rng.uniform(0.3, 0.9)), np.array([x, y, x + w, y + h]))
            )
        return sorted(out, key=lambda d: -d.score)

    def _jitter(self, size: np.ndarray) -> np.ndarray:
        return self.rng.normal(0.0, self.box_jitter, 4) * size

    def _clip(self, box: np.ndarray) -> np.ndarray:
        x1, x2 = np.clip(np.sort(box[[0, 2]]), 0, self.width)
        y1, y2 = np.clip(np.sort(box[[1, 3]]), 0, self.height)
        return np.array([x1, y1, x2, y2])
