"""Without a gyroscope: the turn rate a motion model carries on where nothing measures the turn."""

from __future__ import annotations

import gtsam
import numpy as np

# s: a hand or a drone keeps turning for a moment after the odometry last measured it, not long
_MEMORY_S = 0.5


class TurnMemory:
    """The odometry's last measured turn rate ``rate`` (3,) rad/s in the body frame, fading
    with a time constant of half a second over the intervals no odometry measured."""

    def __init__(self) -> None:
        self.rate = np.zeros(3)

    def measured(self, R_step: np.ndarray, dt: float) -> None:
        """The odometry turned the body by ``R_step`` (3, 3) over ``dt`` s."""
        if dt > 0.0:
            self.rate = gtsam.Rot3.Logmap(gtsam.Rot3(R_step)) / dt

    def fade(self, dt: float) -> None:
        """``dt`` s went by without a measured turn."""
        self.rate = self.rate * np.exp(-max(dt, 0.0) / _MEMORY_S)

    def forget(self) -> None:
        """A (re)start: nothing is known of the turn."""
        self.rate = np.zeros(3)
