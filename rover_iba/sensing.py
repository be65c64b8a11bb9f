"""Simulated range sensors: beams and sectors cast against a world, with seeded noise.

Each beam reports the nearest return inside its field of view (several rays spread across the
FOV, the minimum kept), as a sonar or ArduPilot's proximity sectors do. Ranges are measured
from the vehicle's centre. Noise is Gaussian with sigma proportional to range; a dropout is
reported as NaN (no valid reading). Randomness comes only from the Generator passed in.
"""

from __future__ import annotations

import math

import numpy as np

from rover_iba.config import SensorLayout
from rover_iba.geometry import Solids
from rover_iba.types import FloatArray, Pose2D, RangeScan

RAY_SPACING_RAD = math.radians(1.0)  # a real sector reports the nearest return anywhere in it


class RangeSimulator:
    """Precomputes the sub-rays of a layout so each scan is one vectorised ray cast."""

    def __init__(self, layout: SensorLayout) -> None:
        self.layout = layout
        self.bearing, self.fov, self.min_range, self.max_range = layout.arrays()
        offsets: list[FloatArray] = []
        owners: list[FloatArray] = []
        for i, (b, f) in enumerate(zip(self.bearing, self.fov, strict=True)):
            k = max(1, math.ceil(f / RAY_SPACING_RAD))
            rel = np.linspace(-f / 2, f / 2, k + 1) if k > 1 else np.array([0.0])
            offsets.append(b + rel)
            owners.append(np.full(len(rel), i))
        self.ray_bearing = np.concatenate(offsets)
        self.ray_owner = np.concatenate(owners).astype(np.int64)
        self.cast_range = float(self.max_range.max())

    def scan(self, solids: Solids, pose: Pose2D, rng: np.random.Generator | None = None) -> RangeScan:
        hits = solids.ray_cast(pose.x_m, pose.y_m, pose.yaw_rad + self.ray_bearing, self.cast_range)
        ranges = np.full(len(self.bearing), np.inf)
        np.minimum.at(ranges, self.ray_owner, hits)
        ranges = np.where(ranges <= self.max_range, ranges, np.inf)
        lay = self.layout
        if rng is not None and (lay.noise_sigma_frac > 0 or lay.dropout_prob > 0):
            finite = np.isfinite(ranges)
            noise = rng.standard_normal(len(ranges)) * lay.noise_sigma_frac
            ranges = np.where(finite, ranges * (1.0 + noise), ranges)
            ranges = np.where(finite & (ranges > self.max_range), np.inf, ranges)
            drop = rng.random(len(ranges)) < lay.dropout_prob
            ranges = np.where(drop, np.nan, ranges)
        ranges = np.where(ranges < self.min_range, np.nan, ranges)  # below minimum: invalid
        return RangeScan.from_sequences(self.bearing, self.fov, ranges, self.min_range, self.max_range)
