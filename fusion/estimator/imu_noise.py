"""The IMU noise an estimator uses: calibration's densities, each overridden by fusion.imu."""

from __future__ import annotations

from dataclasses import dataclass

from fusion.estimator.config import ImuNoiseOverride
from semantic.types import ImuNoise

NO_IMU_NOISE = "IMU samples but no noise densities (set all four of fusion.imu.*)"


@dataclass(frozen=True)
class ImuDensities:
    """Continuous densities actually used: calibration, config overrides, times noise_scale."""

    gyro: float  # rad/s/sqrt(Hz)
    accel: float  # m/s^2/sqrt(Hz)
    gyro_walk: float  # rad/s^2/sqrt(Hz)
    accel_walk: float  # m/s^3/sqrt(Hz)


def imu_densities(calibrated: ImuNoise | None, override: ImuNoiseOverride) -> ImuDensities | None:
    """None when neither the calibration nor the overrides give all four densities: the four
    overrides alone are a complete model (a sequence whose calibration has none)."""

    def pick(value: float | None, name: str) -> float | None:
        if value is None:
            value = None if calibrated is None else getattr(calibrated, name)
        return None if value is None else value * override.noise_scale

    values = (
        pick(override.gyro_noise_density, "gyro_noise_density"),
        pick(override.accel_noise_density, "accel_noise_density"),
        pick(override.gyro_random_walk, "gyro_random_walk"),
        pick(override.accel_random_walk, "accel_random_walk"),
    )
    if any(v is None for v in values):
        return None
    return ImuDensities(*values)  # type: ignore[arg-type]
