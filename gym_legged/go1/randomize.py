"""Domain randomization for the Go1: ranges, presets, per-episode draws.

A :class:`DomainRandomization` holds every range; :data:`PRESETS` names the ones the
project uses. At each reset the env draws one :class:`EpisodeDynamics` from it and writes
it into its own ``MjModel`` (each env, and each robot of a vector env, owns its model).

Sources of the ``"dataset"`` preset: [REF] the DiffuseLoco reference code (friction,
mass, CoM, PD factors, joint friction and damping, action lag); [WTW] walk-these-ways
(motor strength 0.9-1.1); [LEGGED_GYM] sensor noise scales and pushes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gym_legged.go1 import constants as c

Range = tuple[float, float]

#: Per-component sensor noise at ``sensor_noise_scale = 1`` (uniform, +-value): base
#: angular velocity (rad/s), projected gravity (1), joint position (rad), joint velocity
#: (rad/s). [LEGGED_GYM] ``noise_scales`` (ang_vel 0.2, gravity 0.05, dof_pos 0.01,
#: dof_vel 1.5).
SENSOR_NOISE = {"ang_vel": 0.2, "gravity": 0.05, "joint_pos": 0.01, "joint_vel": 1.5}


_NON_NEGATIVE = ("joint_friction_range", "joint_damping_range", "action_latency_range")


@dataclass(frozen=True)
class DomainRandomization:
    """Every randomization range. A range ``(lo, hi)`` is drawn uniformly per episode;
    ``lo == hi`` fixes the value. Each field is also an env keyword of the same name.

    Attributes:
        friction_range: ground and foot sliding friction coefficient.
        added_mass_range: mass added to the trunk (kg), inertia unchanged.
        com_offset_range: offset of the trunk centre of mass along x, y and z (m), each
            axis drawn independently.
        kp_factor_range: factor on the PD stiffness (nominal 35 N m/rad).
        kd_factor_range: factor on the PD damping (nominal 0.5 N m s/rad).
        motor_strength_range: factor on the torque limits (23.7 / 35.55 N m).
        joint_friction_range: dry friction (``frictionloss``) on every joint (N m).
        joint_damping_range: viscous damping on every joint (N m s/rad).
        action_latency_range: delay (s) between the policy's action and its arrival at
            the motors, rounded to physics steps (0.002 s); at most one control period.
        sensor_noise_scale: multiplier on :data:`SENSOR_NOISE` (0 = exact readings).
        ang_vel_noise_scale, gravity_noise_scale, joint_pos_noise_scale,
        joint_vel_noise_scale: a further factor on one channel's noise (the gyro,
            projected gravity, joint angles, joint velocities; 1 in every preset), so
            that one sensor can be made exact (0) or noisier while the others keep
            ``sensor_noise_scale``'s.
        push_interval: seconds between pushes (``None`` = no pushes).
        push_velocity: a push adds a planar base velocity drawn uniformly in
            ``[-push_velocity, push_velocity]`` along x and y (m/s).
    """

    friction_range: Range = (c.GROUND_FRICTION, c.GROUND_FRICTION)
    added_mass_range: Range = (0.0, 0.0)
    com_offset_range: Range = (0.0, 0.0)
    kp_factor_range: Range = (1.0, 1.0)
    kd_factor_range: Range = (1.0, 1.0)
    motor_strength_range: Range = (1.0, 1.0)
    joint_friction_range: Range = (c.JOINT_FRICTION, c.JOINT_FRICTION)
    joint_damping_range: Range = (c.JOINT_DAMPING, c.JOINT_DAMPING)
    action_latency_range: Range = (0.0, 0.0)
    sensor_noise_scale: float = 0.0
    ang_vel_noise_scale: float = 1.0
    gravity_noise_scale: float = 1.0
    joint_pos_noise_scale: float = 1.0
    joint_vel_noise_scale: float = 1.0
    push_interval: float | None = None
    push_velocity: float = 0.0
    _positive: tuple[str, ...] = field(
        default=("friction_range", "kp_factor_range", "kd_factor_range", "motor_strength_range"), repr=False
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if not f.name.endswith("_range"):
                continue
            value = getattr(self, f.name)
            try:
                lo, hi = (float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(f"{f.name} must be a pair (low, high) of numbers, got {value!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise ValueError(f"{f.name} must be finite with low <= high, got {value!r}")
            if f.name in self._positive and lo <= 0:
                raise ValueError(f"{f.name} must be positive (a factor or a coefficient), got {value!r}")
            if f.name in _NON_NEGATIVE and lo < 0:
                raise ValueError(f"{f.name} must be non-negative, got {value!r}")
            object.__setattr__(self, f.name, (lo, hi))
        if self.action_latency_range[1] > c.CONTROL_DT + 1e-12:
            raise ValueError(
                f"action_latency_range may not exceed one control period ({c.CONTROL_DT} s), "
                f"got {self.action_latency_range!r}"
            )
        for name in ("sensor_noise_scale", *(f"{k}_noise_scale" for k in SENSOR_NOISE), "push_velocity"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.push_interval is not None and not (
            isinstance(self.push_interval, (int, float)) and self.push_interval > 0
        ):
            raise ValueError(f"push_interval must be a positive number of seconds or None, got {self.push_interval!r}")

    @classmethod
    def fields_as_keywords(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if not f.name.startswith("_"))

    def sample(self, rng: np.random.Generator, physics_dt: float = c.PHYSICS_DT) -> EpisodeDynamics:
        """Draw one episode's dynamics (the latency rounded to whole physics steps of ``physics_dt``)."""

        def u(r: Range) -> float:
            return float(r[0]) if r[0] == r[1] else float(rng.uniform(*r))

        lo, hi = self.com_offset_range
        latency_steps = round(u(self.action_latency_range) / physics_dt)
        return EpisodeDynamics(
            friction=u(self.friction_range),
            added_mass=u(self.added_mass_range),
            com_offset=tuple(float(v) for v in (rng.uniform(lo, hi, 3) if lo != hi else np.full(3, lo))),
            kp_factor=u(self.kp_factor_range),
            kd_factor=u(self.kd_factor_range),
            motor_strength=u(self.motor_strength_range),
            joint_friction=u(self.joint_friction_range),
            joint_damping=u(self.joint_damping_range),
            latency_steps=int(latency_steps),
            physics_dt=float(physics_dt),
        )


@dataclass(frozen=True)
class EpisodeDynamics:
    """One draw of :class:`DomainRandomization`, as applied to the model."""

    friction: float = c.GROUND_FRICTION
    added_mass: float = 0.0
    com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    kp_factor: float = 1.0
    kd_factor: float = 1.0
    motor_strength: float = 1.0
    joint_friction: float = c.JOINT_FRICTION
    joint_damping: float = c.JOINT_DAMPING
    latency_steps: int = 0
    physics_dt: float = c.PHYSICS_DT  # the step of latency_steps (s)

    #: Names of :meth:`as_array`'s entries, in order.
    NAMES = (
        "friction", "added_mass", "com_offset_x", "com_offset_y", "com_offset_z", "kp_factor",
        "kd_factor", "motor_strength", "joint_friction", "joint_damping", "action_latency",
    )  # fmt: skip

    def as_array(self) -> np.ndarray:
        """The draw as a float32 vector named by :attr:`NAMES` (latency in seconds)."""
        return np.array(
            [
                self.friction, self.added_mass, *self.com_offset, self.kp_factor, self.kd_factor,
                self.motor_strength, self.joint_friction, self.joint_damping,
                self.latency_steps * self.physics_dt,
            ],
            dtype=np.float32,
        )  # fmt: skip


PRESETS: dict[str, DomainRandomization] = {
    # Nominal model, exact sensors.
    "none": DomainRandomization(),
    # The dataset's ranges (Algorithm 1, "sample environment dynamics").
    "dataset": DomainRandomization(
        friction_range=(0.25, 1.75),
        added_mass_range=(-0.5, 0.5),
        com_offset_range=(-0.01, 0.01),
        kp_factor_range=(0.8, 1.2),
        kd_factor_range=(0.8, 1.2),
        motor_strength_range=(0.9, 1.1),
        joint_friction_range=(0.03, 0.08),
        joint_damping_range=(0.02, 0.06),
        action_latency_range=(0.0, 0.012),
        sensor_noise_scale=1.0,
        push_interval=8.0,
        push_velocity=0.5,
    ),
    # The paper's "w/o Rand" dataset: everything off except ground friction.
    "friction_only": DomainRandomization(friction_range=(0.25, 1.75)),
    # Evaluation's "shifted" condition: wider than the dataset, the stand-in for reality.
    "shifted": DomainRandomization(
        friction_range=(0.2, 2.0),
        added_mass_range=(-1.0, 1.5),
        com_offset_range=(-0.02, 0.02),
        kp_factor_range=(0.75, 1.25),
        kd_factor_range=(0.7, 1.3),
        motor_strength_range=(0.85, 1.15),
        joint_friction_range=(0.02, 0.1),
        joint_damping_range=(0.01, 0.08),
        action_latency_range=(0.0, 0.016),
        sensor_noise_scale=1.5,
        push_interval=5.0,
        push_velocity=0.6,
    ),
}
# Training past the shifted condition: its ranges, with the PD factors, the trunk's added mass
# and the action latency widened beyond them, so that the evaluation's softest, heaviest and
# slowest robots lie inside the training range rather than on its edge (``distill-expert
# --randomization wide``).
PRESETS["wide"] = dataclasses.replace(
    PRESETS["shifted"],
    added_mass_range=(-1.0, 2.0),
    kp_factor_range=(0.65, 1.35),
    kd_factor_range=(0.6, 1.4),
    action_latency_range=(0.0, 0.02),
)


def resolve(randomization: str | DomainRandomization, overrides: dict) -> DomainRandomization:
    """A preset name (or an instance) with keyword ``overrides`` (``None`` values ignored)."""
    if isinstance(randomization, str):
        if randomization not in PRESETS:
            raise ValueError(f"randomization must be one of {sorted(PRESETS)}, got {randomization!r}")
        base = PRESETS[randomization]
    elif isinstance(randomization, DomainRandomization):
        base = randomization
    else:
        raise ValueError(
            f"randomization must be a preset name {sorted(PRESETS)} or a DomainRandomization, got {randomization!r}"
        )
    given = {k: v for k, v in overrides.items() if v is not None}
    return dataclasses.replace(base, **given) if given else base


def check_overrides(randomization: str | DomainRandomization, overrides: Mapping[str, Any] | None,
                    reserved: Mapping[str, str] | None = None,
                    extra: Mapping[str, str] | None = None) -> dict[str, Any]:  # fmt: skip
    """Keyword ``overrides`` of ``randomization`` (a preset name or an instance), validated.

    Keys are :class:`DomainRandomization` fields (each also an env keyword): ranges as
    ``(low, high)``, scalars as numbers. ``reserved`` maps keys the caller sets another way
    to how (e.g. ``{"push_velocity": "--push-velocity"}``); ``extra`` maps keys that are not
    the randomization's but the caller takes beside it to what they are (e.g.
    ``{"physics_dt": "the physics timestep, e.g. 0.004"}``): they are listed among the valid
    keys, left to the caller to check, and left out of the result. ValueError names the
    problem; returns the overrides with ranges as tuples of floats.
    """
    if not overrides:
        return {}
    reserved, extra = reserved or {}, extra or {}
    fields = DomainRandomization.fields_as_keywords()
    valid = [k for k in fields if k not in reserved]
    unknown = sorted(k for k in overrides if k not in fields and k not in extra)
    if unknown:
        also = "".join(f", and {k} ({what})" for k, what in extra.items())
        raise ValueError(f"unknown randomization override(s) {unknown}; valid keys: {valid}{also}")
    overrides = {k: v for k, v in overrides.items() if k not in extra}
    if not overrides:
        return {}
    taken = sorted(k for k in overrides if k in reserved)
    if taken:
        raise ValueError(f"{taken} cannot be overridden here: set {', '.join(reserved[k] for k in taken)} instead")
    if any(v is None for v in overrides.values()):
        hint = "" if "push_velocity" in reserved else " (to turn pushes off, set push_velocity to 0)"
        raise ValueError(f"an override needs a value{hint}")
    rand = resolve(randomization, dict(overrides))  # the preset's own checks
    return {k: getattr(rand, k) for k in overrides}


class ModelRandomizer:
    """Writes :class:`EpisodeDynamics` into one ``MjModel``, from its nominal values."""

    def __init__(self, model, ground_geoms: np.ndarray, foot_geoms: np.ndarray, trunk_body: int) -> None:
        self.model = model
        self.ground_geoms = ground_geoms
        self.foot_geoms = foot_geoms
        self.trunk = trunk_body
        self.friction_geoms = np.concatenate([ground_geoms, foot_geoms])
        self.nominal = {
            "geom_friction": model.geom_friction[self.friction_geoms, 0].copy(),
            "trunk_mass": float(model.body_mass[trunk_body]),
            "trunk_ipos": model.body_ipos[trunk_body].copy(),
            "gainprm": model.actuator_gainprm[:, 0].copy(),
            "biasprm": model.actuator_biasprm[:, 1:3].copy(),
            "forcerange": model.actuator_forcerange.copy(),
            "actfrcrange": model.jnt_actfrcrange.copy(),
        }
        self.dof = np.arange(6, model.nv)

    def apply(self, d: EpisodeDynamics) -> None:
        m, n = self.model, self.nominal
        m.geom_friction[self.friction_geoms, 0] = d.friction
        m.body_mass[self.trunk] = n["trunk_mass"] + d.added_mass
        m.body_ipos[self.trunk] = n["trunk_ipos"] + np.asarray(d.com_offset)
        kp = n["gainprm"] * d.kp_factor
        m.actuator_gainprm[:, 0] = kp
        m.actuator_biasprm[:, 1] = -kp
        m.actuator_biasprm[:, 2] = n["biasprm"][:, 1] * d.kd_factor
        m.actuator_forcerange[:] = n["forcerange"] * d.motor_strength
        m.jnt_actfrcrange[:] = n["actfrcrange"] * d.motor_strength
        m.dof_frictionloss[self.dof] = d.joint_friction
        m.dof_damping[self.dof] = d.joint_damping
