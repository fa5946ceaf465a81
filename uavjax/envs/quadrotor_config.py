"""Configuration of the quadrotor tracking task (:class:`QuadrotorConfig`), validated at construction."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

from uavjax.envs import quadrotor_dynamics as qd
from uavjax.envs import quadrotor_references as qref
from uavjax.errors import ConfigError
from uavjax.validation import PARAMETER_PAIRS, parameter_pairs

INITIAL_STATES: tuple[str, ...] = ("reference", "rest", "random", "recovery")
REFERENCE_DISTRIBUTIONS: tuple[str, ...] = ("none", "train")
POSITION_COSTS: tuple[str, ...] = ("squared", "distance")


def _check(ok: bool, field: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ConfigError(f"QuadrotorConfig.{field} = {value!r} is invalid: allowed {allowed}")


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclasses.dataclass(frozen=True)
class QuadrotorConfig:
    """Everything that defines one quadrotor tracking task; validated, static under ``jit``.

    Attributes (each entry is also the help of its command-line flag):
      dt: policy step, s (default 0.01: 100 Hz).
      substeps: RK4 steps per policy step (``docs/quadrotor.md`` measures the error).
      episode_steps: N, steps per episode (a time limit; default 1000: 10 s).
      trajectory: family name (``hover``, ``circle``, ``helix``, ``figure8``).
      trajectory_params: overrides of that family's parameters.
      reference_distribution: ``"none"`` (the reference above) or ``"train"`` (drawn per reset).
      training_families: the families ``"train"`` draws from, uniformly (default: all four).
      preview_steps: look-ahead times of the observation's reference offsets, in steps (≥ 1).
      mass … gravity: the nominal vehicle the controllers are given (kg, kg m², m, N, m, s, m/s²).
      mass_spread … motor_time_constant_spread: s ∈ [0, 1); each episode's vehicle is
        ``nominal·(1 + U[-s, s])``, axes and motors drawn apart.
      external_force: constant world-frame force ``(x, y, z)``, N.
      force_noise_std: stationary std σ of an Ornstein–Uhlenbeck force per axis (0: off),
        ``d' = ρ d + σ √(1 - ρ²) ε``, ``ρ = exp(-dt / force_noise_correlation_time)``.
      force_noise_correlation_time: s, ≥ 0 (0: white noise).
      initial_state: ``"reference"`` (on it, with the attitude and rates its acceleration and jerk
        need), ``"rest"`` (hovering at its start), ``"random"`` (``"reference"`` perturbed) or
        ``"recovery"`` (``"reference"`` perturbed, the attitude by a rotation vector drawn uniformly
        in the ball of radius ``initial_tilt_range``: the tilt never exceeds it).
      initial_position_range … initial_rate_range: the ``"random"``/``"recovery"`` half-widths per
        axis (m, m/s, rad, rad/s; ``"random"`` draws each rotation-vector component in ±tilt range).
      position_weight … action_rate_weight: weights of the cost ``|e_p|²``, ``|e_v|²``,
        ``1 - b₃·b̂₃,ref``, ``1 - cos ψ``, ``|u_t - u_{t-1}|²`` after the step (``reward = -cost``).
      position_cost: ``"squared"`` (the term ``|e_p|²``) or ``"distance"`` (``|e_p|``, whose slope
        stays ``position_weight`` near the target instead of vanishing).
      termination_penalty: subtracted from the reward of a terminating step.
      max_position_error: the episode terminates when ``|e_p|`` exceeds it (m).
      ground_height: ... or when the vehicle's z falls below it (m).
      privileged_observation: append the critic's extras (``PRIVILEGED_LAYOUT``); actors skip them.
      integral_observation: append ``dt·Σ_{s<t} e_p(s)`` (m s), the integral Lee's controller keeps.
    """

    dt: float = 0.01
    substeps: int = 1
    episode_steps: int = 1000
    trajectory: str = "figure8"
    trajectory_params: Any = ()
    reference_distribution: str = "none"
    training_families: tuple[str, ...] = qref.FAMILIES
    preview_steps: tuple[int, ...] = (5, 10, 20, 30)
    mass: float = qd.MASS
    inertia: tuple[float, float, float] = qd.INERTIA
    arm: float = qd.ARM
    max_thrust: float = qd.MAX_THRUST
    torque_ratio: float = qd.TORQUE_RATIO
    motor_time_constant: float = qd.MOTOR_TIME_CONSTANT
    gravity: float = qd.GRAVITY
    mass_spread: float = 0.0
    inertia_spread: float = 0.0
    max_thrust_spread: float = 0.0
    motor_time_constant_spread: float = 0.0
    external_force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    force_noise_std: float = 0.0
    force_noise_correlation_time: float = 0.0
    initial_state: str = "reference"
    initial_position_range: float = 0.1
    initial_velocity_range: float = 0.2
    initial_tilt_range: float = 0.1
    initial_rate_range: float = 0.5
    position_weight: float = 1.0
    velocity_weight: float = 0.05
    attitude_weight: float = 0.02
    yaw_weight: float = 0.02
    action_rate_weight: float = 0.01
    position_cost: str = "squared"
    termination_penalty: float = 10.0
    max_position_error: float = 1.0
    ground_height: float = 0.0
    privileged_observation: bool = False
    integral_observation: bool = False

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        params = parameter_pairs(self.trajectory_params)
        _check(params is not None, "trajectory_params", self.trajectory_params, PARAMETER_PAIRS)
        set_("trajectory_params", params)
        _check(isinstance(self.trajectory, str) and self.trajectory in qref.QUADROTOR_REFERENCES,
               "trajectory", self.trajectory, f"one of {sorted(qref.QUADROTOR_REFERENCES)}")
        try:
            qref.get_family(self.trajectory).params(dict(params))
        except ValueError as e:
            _check(False, "trajectory_params", dict(params), f"the parameters of "
                   f"{self.trajectory!r} in range ({e})")
        families = self.training_families
        ok = (isinstance(families, (tuple, list)) and len(families) > 0 and len(set(families)) == len(families)
              and all(f in qref.FAMILIES for f in families))
        _check(ok, "training_families", families, f"a non-empty tuple of distinct names of {qref.FAMILIES}")
        set_("training_families", tuple(families))
        _check(self.reference_distribution in REFERENCE_DISTRIBUTIONS, "reference_distribution",
               self.reference_distribution, f"one of {REFERENCE_DISTRIBUTIONS}")
        _check(self.position_cost in POSITION_COSTS, "position_cost", self.position_cost,
               f"one of {POSITION_COSTS}")
        _check(self.initial_state in INITIAL_STATES, "initial_state", self.initial_state,
               f"one of {INITIAL_STATES}")
        for name in ("substeps", "episode_steps"):
            value = getattr(self, name)
            _check(isinstance(value, int) and not isinstance(value, bool) and value >= 1, name, value,
                   "an integer >= 1")
        steps = self.preview_steps
        ok = isinstance(steps, (tuple, list)) and all(
            isinstance(k, int) and not isinstance(k, bool) and k >= 1 for k in steps)
        _check(ok, "preview_steps", steps, "a tuple of integers >= 1 (steps ahead; may be empty)")
        set_("preview_steps", tuple(steps))
        # name: (strictly positive?, unit); None: any finite number
        scalars = {
            "dt": (True, "s"), "mass": (True, "kg"), "arm": (True, "m"),
            "max_thrust": (True, "N per motor"), "torque_ratio": (True, "m"),
            "motor_time_constant": (True, "s"), "gravity": (False, "m/s²"),
            "force_noise_std": (False, "N"), "force_noise_correlation_time": (False, "s"),
            "initial_position_range": (False, "m"), "initial_velocity_range": (False, "m/s"),
            "initial_tilt_range": (False, "rad"), "initial_rate_range": (False, "rad/s"),
            "position_weight": (False, "1/m²"), "velocity_weight": (False, "s²/m²"),
            "attitude_weight": (False, ""), "yaw_weight": (False, ""),
            "action_rate_weight": (False, ""), "termination_penalty": (False, ""),
            "max_position_error": (True, "m"), "ground_height": None,
        }
        for name, rule in scalars.items():
            value = getattr(self, name)
            if rule is None:
                _check(_number(value), name, value, "a finite number (m)")
            else:
                strict, unit = rule
                ok = _number(value) and (value > 0 if strict else value >= 0)
                _check(ok, name, value, f"a finite number {'>' if strict else '>='} 0"
                       + (f" ({unit})" if unit else ""))
            set_(name, float(value))
        for name in ("mass_spread", "inertia_spread", "max_thrust_spread",
                     "motor_time_constant_spread"):
            value = getattr(self, name)
            _check(_number(value) and 0 <= value < 1, name, value,
                   "a number in [0, 1) (relative half-width of the uniform draw)")
            set_(name, float(value))
        for name, allowed in (("inertia", "3 finite numbers > 0 (kg m²)"),
                              ("external_force", "3 finite numbers (N, x y z)")):
            value = getattr(self, name)
            ok = isinstance(value, (tuple, list)) and len(value) == 3 and all(map(_number, value))
            ok = ok and (name != "inertia" or all(v > 0 for v in value))
            _check(ok, name, value, allowed)
            set_(name, tuple(float(v) for v in value))
        for name in ("privileged_observation", "integral_observation"):
            _check(isinstance(getattr(self, name), bool), name, getattr(self, name), "True or False")
        hover_thrust = self.mass * self.gravity / qd.NUM_MOTORS
        _check(self.max_thrust > hover_thrust, "max_thrust", self.max_thrust,
               f"> the hover thrust m g / 4 = {hover_thrust:.4g} N (else the vehicle cannot fly)")

    def nominal_params(self) -> qd.QuadParams:
        """The nominal :class:`QuadParams` (what the controllers are given)."""
        return qd.QuadParams.create(mass=self.mass, inertia=self.inertia, max_thrust=self.max_thrust,
                                    motor_time_constant=self.motor_time_constant, arm=self.arm,
                                    torque_ratio=self.torque_ratio, gravity=self.gravity)

    @property
    def randomized(self) -> bool:
        """Whether any physical parameter is drawn per episode."""
        return any(getattr(self, n) > 0 for n in RANDOMIZATION_FIELDS)

    @property
    def force_noise_on(self) -> bool:
        return self.force_noise_std > 0

    @property
    def duration(self) -> float:
        """Episode length in s, ``episode_steps · dt``."""
        return self.episode_steps * self.dt

    @property
    def preview_times(self) -> tuple[float, ...]:
        """The look-ahead times of the preview offsets, s."""
        return tuple(k * self.dt for k in self.preview_steps)

    def reference_coefficients(self):
        """The :class:`~uavjax.envs.quadrotor_references.Harmonic` of ``trajectory`` with its params."""
        return qref.get_family(self.trajectory)(**dict(self.trajectory_params))

    def with_reference(self, name: str) -> "QuadrotorConfig":
        """This task on the named evaluation reference (``EVALUATION_REFERENCES``)."""
        if name not in qref.EVALUATION_REFERENCES:
            raise ValueError(f"unknown evaluation reference {name!r}; known: "
                             f"{list(qref.EVALUATION_REFERENCES)}")
        family, params = qref.EVALUATION_REFERENCES[name]
        return self.replace(trajectory=family, trajectory_params=params, reference_distribution="none")

    def nominal(self) -> "QuadrotorConfig":
        """This task with every randomisation and external force off."""
        defaults = QuadrotorConfig()
        return self.replace(**{n: getattr(defaults, n) for n in RANDOMIZATION_FIELDS + FORCE_FIELDS})

    def replace(self, **overrides: Any) -> "QuadrotorConfig":
        """A copy with ``overrides``; an unknown field name is an error listing the known ones."""
        _check_fields(overrides)
        return dataclasses.replace(self, **overrides)

    def evaluation_config(self) -> "QuadrotorConfig":
        """The deterministic evaluation task: the nominal vehicle, no force, started on the fixed reference."""
        return self.nominal().replace(reference_distribution="none", initial_state="reference")

    def to_dict(self) -> dict:
        """The fields as JSON data: tuples as lists, ``trajectory_params`` as a mapping."""
        d = dataclasses.asdict(self)
        d["trajectory_params"] = dict(self.trajectory_params)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "QuadrotorConfig":
        """The config of a :meth:`to_dict` output (missing fields default; bad ones: ``ConfigError``)."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"a QuadrotorConfig dict is expected, got {type(d).__name__}")
        _check_fields(d)
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def _check_fields(names) -> None:
    fields = {f.name for f in dataclasses.fields(QuadrotorConfig)}
    unknown = sorted(set(names) - fields)
    if unknown:
        raise ConfigError(f"unknown QuadrotorConfig field(s) {unknown}; known fields: {sorted(fields)}")


RANDOMIZATION_FIELDS: tuple[str, ...] = (
    "mass_spread", "inertia_spread", "max_thrust_spread", "motor_time_constant_spread")
FORCE_FIELDS: tuple[str, ...] = ("external_force", "force_noise_std", "force_noise_correlation_time")

RANDOMIZED_OVERRIDES: dict[str, Any] = dict(
    mass_spread=0.1, inertia_spread=0.2, max_thrust_spread=0.1, motor_time_constant_spread=0.3,
    force_noise_std=0.006, force_noise_correlation_time=0.5)
"""The ``quadrotor_randomized`` preset: mass ±10 %, inertia ±20 % per axis, f_max ±10 % per motor,
τ_m ±30 %, and an Ornstein–Uhlenbeck force of std 6 mN (2 % of the weight) per axis with a 0.5 s
correlation time."""

RECOVERY_OVERRIDES: dict[str, Any] = dict(
    trajectory="hover", episode_steps=500, initial_state="recovery", initial_position_range=0.5,
    initial_velocity_range=1.0, initial_tilt_range=math.radians(60.0), initial_rate_range=2.0,
    max_position_error=2.0, position_weight=5.0, termination_penalty=500.0, privileged_observation=True)
"""The ``quadrotor_recovery`` preset (Learning to Fly's task): hold the hover point (0, 0, 1) m for
5 s from a start offset per axis by up to 0.5 m and 1 m/s, tilted by a rotation of up to 60° and
spinning at up to 2 rad/s per axis; terminated 2 m away (the offsets alone reach 0.87 m). The
position weight 5 and the crash penalty 500 keep a crash dearer than flying at the farthest start
(γ 0.99: flying at cost c is worth -100 c); the critic reads the privileged extras."""

__all__ = ["FORCE_FIELDS", "INITIAL_STATES", "POSITION_COSTS", "QuadrotorConfig", "RANDOMIZATION_FIELDS",
           "RANDOMIZED_OVERRIDES", "RECOVERY_OVERRIDES", "REFERENCE_DISTRIBUTIONS"]
