"""Depth-sensor noise after Handa et al. 2014 (ICL-NUIM), vectorised (paper §6.1).

The paper adds this model to Habitat's depth; we add it to our renderers' depth. Three effects,
in the order the model applies them to a noiseless depth image Z (metres):

1. lateral shift: each pixel reads the depth of a neighbour at (u + n_u, v + n_v),
   n ~ N(0, σ_s²) pixels, rounded to the nearest pixel (nearest rather than bilinear reads keep
   every depth on a real surface instead of inventing points between foreground and background);
2. disparity noise and quantisation: ``Z' = c / ⌊c / Z + N(0, σ_d²) + 0.5⌋``, i.e. Gaussian
   noise on the disparity in sub-pixel units, then rounding to the nearest unit; with the
   paper's c = 35130 for depth in cm (Kinect: f = 585 px, b = 7.5 cm, 1/8-pixel disparity steps)
   depth comes in steps of Z² / c, and σ_d = 1/6 of a step;
3. range: depths outside [min_range, max_range] become 0 (invalid), as a RealSense reports them.

Invalid input (0) stays invalid, and a pixel shifted onto an invalid neighbour becomes invalid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Parameters of the Handa et al. 2014 depth noise model (their values are the defaults)."""

    enabled: bool = True
    """False: depth passes through unchanged except for the range limits."""
    lateral_shift_std_px: float = 0.5
    """σ_s of the per-pixel Gaussian read-position shift, pixels (Handa: 1/2)."""
    disparity_constant_m: float = 351.3
    """c of Z' = c / ⌊c / Z + N + 0.5⌋ for Z in metres: Handa's 35130 (Z in cm) / 100."""
    disparity_noise_std: float = 1.0 / 6.0
    """σ_d of the Gaussian added to the disparity, in disparity steps (Handa: variance 1/36)."""
    min_range_m: float = 0.2
    """Nearer depths are invalid, metres (D435i minimum depth at 640x480 is about 0.2–0.3 m)."""
    max_range_m: float = 4.5
    """Farther depths are invalid, metres (within the 4–5 m a D435i indoors measures reliably)."""

    def __post_init__(self) -> None:
        if self.lateral_shift_std_px < 0 or self.disparity_noise_std < 0:
            raise ValueError("depth noise: standard deviations must be >= 0")
        if self.disparity_constant_m <= 0:
            raise ValueError(f"depth noise: disparity_constant_m must be > 0, got {self.disparity_constant_m}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError(f"depth noise: expected 0 <= min_range < max_range, "
                             f"got {self.min_range_m}, {self.max_range_m}")

    def depth_step_m(self, depth_m: float) -> float:
        """Quantisation step of the depth at ``depth_m`` (one disparity unit), metres."""
        return depth_m**2 / self.disparity_constant_m


def shift_laterally(depth_m: np.ndarray, std_px: float, rng: np.random.Generator) -> np.ndarray:
    """Each pixel of ``depth_m`` (H, W) reads the pixel nearest to a Gaussian-shifted position."""
    if depth_m.ndim != 2:
        raise ValueError(f"depth: expected (H, W), got {depth_m.shape}")
    height, width = depth_m.shape
    rows = np.rint(np.arange(height)[:, None] + rng.normal(0.0, std_px, depth_m.shape)).astype(np.intp)
    cols = np.rint(np.arange(width)[None, :] + rng.normal(0.0, std_px, depth_m.shape)).astype(np.intp)
    return depth_m[np.clip(rows, 0, height - 1), np.clip(cols, 0, width - 1)]


def quantise_disparity(depth_m: np.ndarray, config: DepthNoiseConfig,
                       rng: np.random.Generator) -> np.ndarray:
    """Handa's disparity model on valid (> 0) depths: Gaussian disparity noise, then rounding."""
    valid = depth_m > 0
    disparity = np.zeros(depth_m.shape)
    disparity[valid] = config.disparity_constant_m / depth_m[valid]
    disparity[valid] += rng.normal(0.0, config.disparity_noise_std, np.count_nonzero(valid))
    steps = np.floor(disparity + 0.5)
    noisy = np.zeros(depth_m.shape)
    measurable = valid & (steps > 0)
    noisy[measurable] = config.disparity_constant_m / steps[measurable]
    return noisy


def apply_depth_noise(depth_m: np.ndarray, config: DepthNoiseConfig,
                      rng: np.random.Generator) -> np.ndarray:
    """Noisy depth (H, W) float32 metres from noiseless ``depth_m`` (H, W), 0 = invalid."""
    depth_m = np.asarray(depth_m, dtype=np.float64)
    if depth_m.ndim != 2:
        raise ValueError(f"depth: expected (H, W), got {depth_m.shape}")
    if config.enabled:
        depth_m = quantise_disparity(shift_laterally(depth_m, config.lateral_shift_std_px, rng), config, rng)
    in_range = (depth_m >= config.min_range_m) & (depth_m <= config.max_range_m)
    return np.where(in_range, depth_m, 0.0).astype(np.float32)


def depth_to_uint16(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Depth in units of ``depth_scale`` metres as uint16 (0 stays 0; too far for uint16 -> 0)."""
    units = np.rint(np.asarray(depth_m, dtype=np.float64) / depth_scale)
    return np.where((units > 0) & (units <= np.iinfo(np.uint16).max), units, 0).astype(np.uint16)
