"""Model parameters: the TOML file, validated on load.

Every assumed number of ``docs/model.md`` lives in ``exoserve/data/default.toml``; another file
with the same layout can be loaded with :func:`load_config`. Angles are degrees in the file and
radians on the loaded objects (``*_rad`` properties). Invalid values raise
:class:`~exoserve.errors.ConfigError` naming the field.
"""

from __future__ import annotations

import math
import tomllib
import typing
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from exoserve.errors import ConfigError

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]

DEFAULT_CONFIG = "default.toml"
NO_WEARER = "none"  # the wearer profile name of the empty exo


def _takes_floats(annotation: Any) -> bool:
    """Whether a field's type is a float, or a list, tuple or optional of floats."""
    if annotation is float:
        return True
    return any(_takes_floats(a) for a in typing.get_args(annotation) if a is not type(None))


def no_booleans_for_numbers(model: type[BaseModel], data: Any) -> Any:
    """``data`` (a model's input) unchanged, or ValueError where a field of floats is given
    ``true`` or ``false`` (TOML's booleans would load as 1.0 and 0.0: ``gravity = true`` ran
    with 1 m/s^2). Integer fields refuse booleans already."""
    if isinstance(data, dict):
        for name, field in model.model_fields.items():
            value = data.get(name)
            values = value if isinstance(value, list | tuple) else [value]
            if _takes_floats(field.annotation) and any(isinstance(v, bool) for v in values):
                raise ValueError(f"{name}: a number is needed, got {value!r}")
    return data


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _numbers_not_booleans(cls, data: Any) -> Any:
        return no_booleans_for_numbers(cls, data)


class RobotConfig(_Strict):
    """Geometry and masses [m, kg]; see model.md §1."""

    name: str = Field(min_length=1)
    base_link: str = Field(min_length=1)
    gravity: Positive  # m/s^2
    shoulder_half_width: Positive  # m
    upper_arm_length: Positive  # m
    forearm_length: Positive  # m
    shoulder_mass: Positive  # kg
    upper_arm_mass: Positive  # kg
    elbow_mass: Positive  # kg
    forearm_mass: Positive  # kg
    joint_piece_radius: Positive  # m
    effort_limit: Positive  # N m
    velocity_limit: Positive  # rad/s


class MuscleConfig(_Strict):
    """One pneumatic artificial muscle (model.md §2)."""

    diameter: Positive  # m
    nominal_length: Positive  # m
    min_length_ratio: float = Field(gt=0, lt=1)  # Lmin / Ln
    kappa0: Positive  # N/m^2 per muscle
    kappa1: Positive  # N/(kPa m^2) per muscle

    @property
    def max_contraction(self) -> float:
        """Cmax = Ln - Lmin [m]."""
        return self.nominal_length * (1.0 - self.min_length_ratio)


class PressureConfig(_Strict):
    """Supply pressure range [kPa]."""

    min_kpa: NonNegative
    max_kpa: Positive

    @model_validator(mode="after")
    def _ordered(self) -> PressureConfig:
        if self.min_kpa >= self.max_kpa:
            raise ValueError(f"min_kpa ({self.min_kpa}) must be below max_kpa ({self.max_kpa})")
        return self


class LimitsConfig(_Strict):
    """Bounds on planner inputs (practical, assumed)."""

    max_hand_force: Positive  # N
    min_target_stiffness: Positive  # N/m
    max_target_stiffness: Positive  # N/m
    max_pressure_weight: Positive = 1e4  # kPa, smooth's pressure_weight (far above any useful one)

    @model_validator(mode="after")
    def _ordered(self) -> LimitsConfig:
        if self.min_target_stiffness >= self.max_target_stiffness:
            raise ValueError("min_target_stiffness must be below max_target_stiffness")
        return self


class PlanningConfig(_Strict):
    """Planner settings (assumed)."""

    # kPa: weight rho of the total pressure in the smooth objective
    # sum (p - p_prev)^2 [kPa^2] + rho sum p [kPa^2]: pulls chained plans back toward less air.
    smooth_pressure_weight: NonNegative = 0.0
    # N m/rad: every plan of the full model keeps the smallest eigenvalue of
    # K = diag(Kq) + H at least this large (a stable equilibrium with a margin).
    stability_margin: NonNegative = 0.0
    # rad: a guided path of hand positions whose IK moves a joint by more than this from one
    # point to the next is refused (a jump of the redundant joint, which no guidance follows).
    guide_max_joint_step: Positive = 0.2
    # s: two points of a guided path closer in t than this are refused: the path's joint
    # velocities and accelerations are finite differences of q over t, and closer points turn
    # the angles' rounding (~1e-16 rad) into feedforward torques (10^3 N m at 1e-9 s apart)
    guide_min_interval: Positive = 0.001
    # rad/s and rad/s^2: a guided path whose joint velocities or accelerations (differences of q
    # over t) exceed these is refused, naming the point: a glitch in q (one sample 0.2 rad off at
    # 90 Hz: ~810 rad/s^2) or points too close for their change fed forward as 10^3-10^5 N m.
    # Above a brisk exercise's (a minimum-jerk 1 rad move in 0.5 s: 3.8 rad/s, 23 rad/s^2)
    guide_max_joint_speed: Positive = 8.0
    guide_max_joint_acceleration: Positive = 100.0


class DynamicsConfig(_Strict):
    """The arm in motion (docs/simulation.md), assumed."""

    joint_damping: NonNegative = 0.3  # N m s/rad, viscous, each joint
    step: Positive = 0.001  # s, the simulation's fixed integration step


class ValvesConfig(_Strict):
    """Each bundle's pressure follows its command: dp/dt = clip((p_cmd - p)/tau, +-rate)."""

    time_constant: float = Field(0.03, gt=0, le=10.0, allow_inf_nan=False)  # s, the first-order lag tau_v
    max_rate: Positive = 3000.0  # kPa/s, the rate limit


class UserConfig(_Strict):
    """The user's hand coupled to the device's: F_u = K (X_u - X) + D (dX_u/dt - dX/dt)."""

    stiffness: Positive = 2000.0  # N/m, K_u, a human arm's impedance
    damping: NonNegative = 30.0  # N s/m, D_u


class ControllerConfig(_Strict):
    """The planning loop of a simulation."""

    frame_rate: float = Field(90.0, gt=0, le=10000.0, allow_inf_nan=False)  # Hz, plans per second
    # s, how old the sensed pose is when a plan starts
    sensor_delay: float = Field(0.0, ge=0, le=1.0, allow_inf_nan=False)
    # predict looks ahead by this fraction of (valve time constant + sensor delay + half a frame)
    predict_lookahead: float = Field(0.25, ge=0, le=4.0, allow_inf_nan=False)
    # render's intended motion indexed by the clock or by the wearer's progress along the stretch
    # (tracked: read from the wearer's own hand; progress: estimated from the device's)
    intent_index: Literal["clock", "progress", "tracked"] = "tracked"
    # progress: a leg's time locks to the clock where the hand's speed falls below this fraction
    # of the intended motion's [1]
    intent_lock_speed: float = Field(0.5, gt=0, lt=1.0, allow_inf_nan=False)
    # the rendering session keeps a plan that misses the lead's reach by less than this [kPa]
    # (the lead then misses it by as much); further, it plans again within the reach
    reach_slack: float = Field(0.5, ge=0, le=100.0, allow_inf_nan=False)
    # render's reference posture: at most this many Gauss-Newton steps a frame [1], fewer once a
    # step moves no joint by more than posture_tolerance [rad]
    posture_iterations: int = Field(8, ge=1, le=100, strict=True)
    posture_tolerance: float = Field(1e-4, gt=0, le=0.1, allow_inf_nan=False)
    # the share [1] of the arm's inverse dynamics of the intended motion that render feeds
    # forward (below 1: a margin against compensating more than the arm's own dynamics)
    feedforward_share: float = Field(0.9, gt=0, le=1.0, allow_inf_nan=False)
    # render's passivity observer counts this many times the arm's kinetic energy [1] as energy
    # the moving arm can still give back to the user when it stops
    observer_reserve: float = Field(1.0, ge=0, le=10.0, allow_inf_nan=False)
    # ... and adds the joint damping that dissipates its excess within this time [s]
    observer_horizon: float = Field(0.15, gt=0, le=10.0, allow_inf_nan=False)
    # rad/s: the fastest joint velocity render estimates from q over t (a sent qd is not
    # scaled); a faster one is scaled down to it and the answer says so. One pose 0.3 rad off swung the
    # reference posture to a corner and the commands by +-70 kPa for 130 ms. Assumed: above a
    # brisk exercise's joint speeds (3-4 rad/s), as [planning] guide_max_joint_speed
    max_joint_speed: float = Field(8.0, gt=0, le=1000.0, allow_inf_nan=False)


class JointConfig(_Strict):
    """One antagonistic joint (model.md §3). Angles in degrees."""

    name: str = Field(min_length=1, pattern=r"^[A-Za-z_][A-Za-z0-9_]*$")
    limits_deg: tuple[Finite, Finite]
    actuation_range_deg: tuple[Finite, Finite]
    pulley_radius: Positive  # m
    muscles_a: int = Field(gt=0, strict=True)
    muscles_b: int = Field(gt=0, strict=True)

    @model_validator(mode="after")
    def _ranges(self) -> JointConfig:
        lo, hi = self.limits_deg
        if lo >= hi:
            raise ValueError(f"limits_deg: lower ({lo}) must be below upper ({hi})")
        qmin, qmax = self.actuation_range_deg
        if qmin >= qmax:
            raise ValueError(f"actuation_range_deg: qmin ({qmin}) must be below qmax ({qmax})")
        if qmin < lo or qmax > hi:
            raise ValueError(f"actuation_range_deg [{qmin}, {qmax}] must lie within limits_deg [{lo}, {hi}]")
        return self

    @property
    def limits_rad(self) -> tuple[float, float]:
        return (math.radians(self.limits_deg[0]), math.radians(self.limits_deg[1]))

    @property
    def actuation_range_rad(self) -> tuple[float, float]:
        return (
            math.radians(self.actuation_range_deg[0]),
            math.radians(self.actuation_range_deg[1]),
        )


# -- the wearer (exoserve.model.wearer turns these into segment bodies) ---------------------
Fraction = Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)]
Share = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]


class SegmentRow(_Strict):
    """One row of de Leva's table 4 (fractions of body mass and of segment length)."""

    mass_fraction: Fraction  # of body mass
    com_fraction: Fraction  # from the proximal joint centre, of the segment's length
    gyration: tuple[Fraction, Fraction, Fraction]  # sagittal, transverse, longitudinal, of length
    length: Positive  # m, the segment's length for the table's mean stature


class SegmentTable(_Strict):
    """de Leva's table for one sex: the arm's three segments and the sample's mean stature."""

    reference_height: Positive  # m
    upper_arm: SegmentRow  # shoulder joint centre -> elbow joint centre
    forearm: SegmentRow  # elbow joint centre -> wrist joint centre
    hand: SegmentRow  # wrist joint centre -> third metacarpale


class WearerConfig(_Strict):
    """One wearer (a named profile of the parameter file, or one request's).

    Attributes:
        sex: ``male`` or ``female`` (which table row).
        body_mass: [kg], in (0, 300].
        height: [m], in (0, 2.5].
        support: [0, 1], the share of the arm's weight the device carries (1: relaxed).
        cuff_upper_arm: [m] from the shoulder joint centre along the upper-arm link, where the
            upper arm is strapped; within (0, upper_arm_length].
        cuff_forearm: [m] from the elbow joint centre along the forearm link; within
            (0, forearm_length].
        com_reference: ``wearer`` (centres of mass by the wearer's own segment lengths) or
            ``link`` (by the exo's link lengths); see the module docstring.
    """

    sex: Literal["male", "female"]
    body_mass: float = Field(gt=0, le=300.0, allow_inf_nan=False)  # kg
    height: float = Field(gt=0, le=2.5, allow_inf_nan=False)  # m
    support: Share
    cuff_upper_arm: float = Field(gt=0, allow_inf_nan=False)  # m
    cuff_forearm: float = Field(gt=0, allow_inf_nan=False)  # m
    com_reference: Literal["wearer", "link"] = "wearer"


class WearerSection(_Strict):
    """The parameter file's ``[wearer]``: the tables, the named profiles and the default one."""

    default: str = NO_WEARER  # profile used when a request names none; "none": the empty exo
    tables: dict[Literal["male", "female"], SegmentTable]
    profiles: dict[str, WearerConfig] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _names(self) -> WearerSection:
        if NO_WEARER in self.profiles:
            raise ValueError(f"profile name {NO_WEARER!r} is reserved for the empty exo")
        if self.default != NO_WEARER and self.default not in self.profiles:
            raise ValueError(f"default {self.default!r} is not one of the profiles {sorted(self.profiles)}")
        return self


class ExoConfig(_Strict):
    """The whole parameter file."""

    robot: RobotConfig
    muscle: MuscleConfig
    pressure: PressureConfig
    limits: LimitsConfig
    planning: PlanningConfig = Field(default_factory=PlanningConfig)
    dynamics: DynamicsConfig = Field(default_factory=DynamicsConfig)
    valves: ValvesConfig = Field(default_factory=ValvesConfig)
    user: UserConfig = Field(default_factory=UserConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    joints: list[JointConfig] = Field(min_length=4, max_length=4)
    wearer: WearerSection | None = None  # None: no table, only the empty exo can be modelled

    @model_validator(mode="after")
    def _pretension(self) -> ExoConfig:
        if self.controller.frame_rate * self.dynamics.step > 1.0:
            raise ConfigError(
                "controller.frame_rate",
                f"{self.controller.frame_rate:g} Hz is faster than the simulation step "
                f"dynamics.step = {self.dynamics.step:g} s allows (one plan per step at most)",
            )
        cmax = self.muscle.max_contraction
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise ValueError(f"joint names must be unique, got {names}")
        for i, j in enumerate(self.joints):
            qmin, qmax = j.actuation_range_rad
            total = j.pulley_radius * (qmax - qmin)
            if total >= cmax:
                raise ConfigError(
                    f"joints.{i}.pulley_radius",
                    f"r*(qmax - qmin) = {total:.6g} m must be below Cmax = Ln - Lmin = "
                    f"{cmax:.6g} m (eq. 25): shrink the pulley radius or the actuation range",
                )
        return self


def _field_path(loc: tuple[int | str, ...]) -> str:
    return ".".join(str(p) for p in loc) or "<root>"


def parse_config(data: dict, source: str = "<dict>") -> ExoConfig:
    """Validate a parameter mapping; raise :class:`ConfigError` naming the first bad field."""
    try:
        return ExoConfig.model_validate(data)
    except ConfigError as exc:
        raise ConfigError(exc.field, f"{str(exc).split(': ', 1)[1]} (in {source})") from None
    except ValidationError as exc:
        err = exc.errors(include_url=False, include_input=False)[0]
        ctx_error = (err.get("ctx") or {}).get("error")
        if isinstance(ctx_error, ConfigError):
            raise ConfigError(ctx_error.field, f"{ctx_error} (in {source})") from None
        raise ConfigError(_field_path(err["loc"]), f"{err['msg']} (in {source})") from None


def read_toml(path: str | Path | None, packaged: str) -> tuple[dict, str]:
    """The TOML file at ``path``, or the packaged ``exoserve/data/<packaged>`` when ``path`` is
    None, as a dict, with the name errors and later checks give it.

    Raises:
        ConfigError: the file cannot be read or is not valid TOML.
    """
    if path is None:
        text = resources.files("exoserve.data").joinpath(packaged).read_text("utf-8")
        source = f"exoserve/data/{packaged}"
    else:
        try:
            text = Path(path).read_text("utf-8")
        except OSError as exc:
            raise ConfigError("<file>", f"cannot read {path}: {exc.strerror}") from None
        except UnicodeDecodeError as exc:
            raise ConfigError(
                "<file>", f"{path} is not UTF-8 text (byte {exc.start}): save it as UTF-8"
            ) from None
        source = str(path)
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("<file>", f"not valid TOML ({exc}) in {source}") from None


def load_config(path: str | Path | None = None) -> ExoConfig:
    """Load the parameter file at ``path``, or the packaged default when ``path`` is None."""
    data, source = read_toml(path, DEFAULT_CONFIG)
    if path is not None:  # a lab's file holds what it changes; the rest is the packaged default
        default = tomllib.loads(resources.files("exoserve.data").joinpath(DEFAULT_CONFIG).read_text("utf-8"))
        data = overlay(default, data, source)
    return parse_config(data, source)


def overlay(base: dict, changes: dict, source: str = "<dict>") -> dict:
    """``base`` with ``changes`` laid over it: tables key by key, ``[[joints]]`` entries by
    their ``name`` (or, without names, by position); other values replaced.

    Raises:
        ConfigError: a joint entry whose name is not one of the base's joints.
    """
    out = dict(base)
    for key, value in changes.items():
        if key == "joints" and isinstance(value, list) and isinstance(base.get(key), list):
            joints = [dict(j) for j in base[key]]
            names = [j.get("name") for j in joints]
            given = [e.get("name") for e in value if isinstance(e, dict) and "name" in e]
            twice = sorted({n for n in given if given.count(n) > 1}, key=str)
            if twice:  # the last entry won without a word
                raise ConfigError(
                    "joints", f"{twice} given more than once: one [[joints]] entry per joint (in {source})"
                )
            for i, entry in enumerate(value):
                if not isinstance(entry, dict):
                    raise ConfigError(f"joints.{i}", f"must be a table (in {source})")
                if "name" in entry and entry["name"] in names:
                    k = names.index(entry["name"])
                elif "name" not in entry and i < len(joints):
                    k = i
                elif len(value) == len(joints):  # a whole list of joints, renamed ones included
                    k = i
                else:
                    raise ConfigError(
                        f"joints.{i}.name",
                        f"no joint {entry.get('name')!r} to change; the defaults have {names} (in {source})",
                    )
                joints[k] = {**joints[k], **entry}
            out[key] = joints
        elif isinstance(value, dict) and isinstance(base.get(key), dict):
            out[key] = overlay(base[key], value, source)
        else:
            out[key] = value
    return out
