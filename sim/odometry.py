"""Wheel odometry as a real differential-drive base reports it: drifting (docs/localisation.md).

The simulated base drives where its odometry says the goal is, as a real one does: the
controller turns and drives until its odometry reads the commanded turn and distance, and the
true motion is what those readings came from. So the odometry pose follows the commanded path
exactly and the true pose strays from it, by:

- systematic errors drawn once per run, the calibration errors UMBmark measures (Borenstein &
  Feng, "Measurement and correction of systematic odometry errors in mobile robots", IEEE T-RA
  1996): a translation scale error (wheel radius, ``scale_error``), a rotation scale error
  (wheelbase, ``turn_error``) and a heading drift while driving straight (unequal wheel
  diameters, ``yaw_drift_deg_per_m``);
- random errors per leg, the odometry motion model of Thrun, Burgard & Fox (Probabilistic
  Robotics, 2005, §5.4): turn noise proportional to the angle turned, distance noise proportional
  to the distance driven.

The defaults are typical of an uncalibrated indoor base (TurtleBot-class): 2 % scale, 2 % of each
turn, 1°/m heading drift, 1 % per-leg noise; after 20 m and a dozen turns the pose is tens of
centimetres off, which is what the localisation stage must take out. ``perfect`` reports the true
motion, as the simulator did before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.geometry import wrap_angle
from common.messages import RobotPose

MODELS = ("drift", "perfect")
"""Odometry models by name."""


@dataclass
class OdometryModelConfig:
    """How the simulated base's odometry errs."""

    model: str = "drift"
    """drift (the errors below) or perfect (odometry is the true motion)."""
    scale_error: float = 0.02
    """Std of the per-run translation scale error (wheel radius calibration), fraction of distance."""
    turn_error: float = 0.02
    """Std of the per-run rotation scale error (wheelbase calibration), fraction of angle turned."""
    yaw_drift_deg_per_m: float = 1.0
    """Std of the per-run heading drift while driving straight (wheel diameter mismatch), degrees per metre."""
    translation_noise: float = 0.01
    """Std of the per-leg distance noise, fraction of the leg's length."""
    rotation_noise: float = 0.01
    """Std of the per-turn noise, fraction of the angle turned."""

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"odometry model: expected one of {', '.join(MODELS)}, got {self.model!r}")
        errors = (self.scale_error, self.turn_error, self.yaw_drift_deg_per_m, self.translation_noise,
                  self.rotation_noise)
        if any(not math.isfinite(e) or e < 0 for e in errors):
            raise ValueError("odometry model: every error std must be finite and >= 0")


@dataclass(frozen=True)
class Leg:
    """One commanded motion in the odometry frame: turn in place by ``turn`` rad, then drive ``distance`` m."""

    turn: float
    distance: float


class DriftingOdometry:
    """The systematic errors of one run, and the true motion behind each commanded leg."""

    def __init__(self, config: OdometryModelConfig, seed: int):
        self.config = config
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x0D0]))
        perfect = config.model == "perfect"
        draw = (lambda std: 0.0) if perfect else (lambda std: float(self.rng.normal(0.0, std)))  # noqa: E731
        self.scale = 1.0 + draw(config.scale_error)
        """Odometry distance per true metre."""
        self.turn_scale = 1.0 + draw(config.turn_error)
        """Odometry angle per true radian."""
        self.drift_rad_per_m = math.radians(draw(config.yaw_drift_deg_per_m))
        """True heading change per metre driven while odometry reads straight."""

    @property
    def perfect(self) -> bool:
        return self.config.model == "perfect"

    def true_leg(self, leg: Leg) -> tuple[float, float, float]:
        """(true turn, true distance, heading drift over the drive) behind a commanded leg."""
        if self.perfect:
            return leg.turn, leg.distance, 0.0
        turn = leg.turn / self.turn_scale * (1.0 + self.rng.normal(0.0, self.config.rotation_noise))
        distance = leg.distance / self.scale * (1.0 + self.rng.normal(0.0, self.config.translation_noise))
        return turn, max(0.0, distance), self.drift_rad_per_m * max(0.0, distance)


def commanded_legs(start: RobotPose, waypoints: np.ndarray, final_yaw: float | None) -> list[Leg]:
    """The turn-then-drive legs that take an odometry pose ``start`` through ``waypoints`` (N, 2)
    to ``final_yaw`` (a last pure turn), as sim.robot.follow_path drives them (legs under 1 mm skipped)."""
    x, y, yaw = start.x, start.y, start.yaw
    legs = []
    for target in np.asarray(waypoints, dtype=np.float64).reshape(-1, 2):
        dx, dy = target[0] - x, target[1] - y
        length = math.hypot(dx, dy)
        if length < 1e-3:
            continue
        heading = math.atan2(dy, dx)
        legs.append(Leg(turn=float(wrap_angle(heading - yaw)), distance=length))
        x, y, yaw = float(target[0]), float(target[1]), heading
    if final_yaw is not None:
        legs.append(Leg(turn=float(wrap_angle(final_yaw - yaw)), distance=0.0))
    return legs


def advance(pose: RobotPose, turn: float, distance: float, drift: float = 0.0) -> RobotPose:
    """``pose`` after turning by ``turn`` and driving ``distance`` along an arc whose heading changes
    by ``drift`` (the chord's heading is the mean of the arc's)."""
    heading = pose.yaw + turn
    chord = heading + drift / 2
    return RobotPose(x=pose.x + distance * math.cos(chord), y=pose.y + distance * math.sin(chord),
                     yaw=float(wrap_angle(heading + drift)))
