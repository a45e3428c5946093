"""Scenarios: the gymnastics band stretched from a start posture and back, and their scene file.

A scene file (TOML; the packaged default ``exoserve/data/band_stretch.toml`` starts 2 cm past
the band's rest length, ``band_stretch_preloaded.toml`` at the gymnastics scene's preloaded
start) names the arm, the
band (anchor [m], stiffness [N/m], rest length [m]), the start posture [deg], the stretch [m]
along the band's line away from its anchor, the speeds [m/s], the user's acceleration [m/s^2]
and the pause [s] before and after. :func:`scenarios` turns it into one :class:`Scenario` per
speed; :func:`reachable_stretch` caps the stretch where the arm can no longer follow the line
(the hand's reach, or a joint at the end of its actuation range); :func:`joint_motion_per_metre`
says how near a singularity the line runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from exoserve.errors import ConfigError
from exoserve.model.config import ExoConfig, no_booleans_for_numbers, read_toml
from exoserve.planning.posture import ReferencePosture
from exoserve.simulation.band import Band
from exoserve.simulation.user import StretchPath
from exoserve.stiffness.exoskeleton import Arm
from exoserve.stiffness.inverse_dynamics import damped_gram_solve

SCENE_FILE = "band_stretch.toml"
# The packaged scenes, by the name ``--scene`` also takes: near the rest length, preloaded, and the
# gymnastics scene's first point (a posture near a singularity along the band's line).
PACKAGED_SCENES = ("band_stretch", "band_stretch_preloaded", "band_stretch_point1")
# The IK's largest miss [m] of a point of the line before the stretch counts as out of reach.
REACH_TOLERANCE = 1e-4
# The step [m] along the line at which the reach is searched.
REACH_STEP = 0.002
# A joint this close [rad] to an end of its actuation range is at that end (the IK clips onto it).
RANGE_EDGE = 1e-9


class SceneFile(BaseModel):
    """The scene file's fields (units in :mod:`exoserve.simulation.scenario`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _numbers_not_booleans(cls, data: Any) -> Any:
        return no_booleans_for_numbers(cls, data)

    name: str = Field(min_length=1)
    arm: str = Field(pattern="^(right|left)$")
    anchor: tuple[float, float, float]
    band_stiffness: float = Field(gt=0, allow_inf_nan=False)  # N/m
    rest_length: float = Field(ge=0, allow_inf_nan=False)  # m
    start_deg: tuple[float, float, float, float]
    stretch: float = Field(gt=0, le=2.0, allow_inf_nan=False)  # m
    speeds: list[float] = Field(min_length=1)  # m/s
    acceleration: float = Field(gt=0, allow_inf_nan=False)  # m/s^2
    pause: float = Field(ge=0, le=10.0, allow_inf_nan=False)  # s


@dataclass(frozen=True)
class Scenario:
    """One run: the band, the arm, the start posture [rad], the user's path, and the stretch
    asked for [m] (the path's own may be less: capped at the reach)."""

    name: str
    arm: str
    band: Band
    start: np.ndarray
    path: StretchPath
    stretch_asked: float
    intended: StretchPath | None = None  # the motion the scene intends (None: the user's path)

    @property
    def intent(self) -> StretchPath:
        """The intended motion (the ``render`` controller's): ``intended``, else the path."""
        return self.path if self.intended is None else self.intended

    @property
    def capped(self) -> bool:
        """Whether the stretch was cut at the arm's reach."""
        return self.path.stretch < self.stretch_asked - 1e-12


def load_scene_file(path: str | Path | None = None) -> SceneFile:
    """Read and check a scene file (default: the packaged one; a name of
    :data:`PACKAGED_SCENES` is that packaged scene).

    Raises:
        ConfigError: naming the field, for unreadable or malformed files.
    """
    if path is not None and str(path).removesuffix(".toml") in PACKAGED_SCENES and not Path(path).exists():
        data, source = read_toml(None, str(path).removesuffix(".toml") + ".toml")
    else:
        if path is not None and not Path(path).exists():
            raise ConfigError(
                "<file>",
                f"no scene file {str(path)!r}: give a path to a scene TOML, or a packaged scene's name "
                f"({', '.join(sorted(PACKAGED_SCENES))})",
            )
        data, source = read_toml(path, SCENE_FILE)
    return _validated(data, source)


def _validated(data: dict, source: str) -> SceneFile:
    try:
        scene = SceneFile.model_validate(data)
    except ValidationError as exc:
        err = exc.errors(include_url=False, include_input=False)[0]
        loc = ".".join(str(p) for p in err["loc"]) or "<root>"
        raise ConfigError(loc, f"{err['msg']} (in {source})") from None
    _check_speeds(scene.speeds, source)
    return scene


def _check_speeds(speeds: list[float], source: str) -> None:
    for i, v in enumerate(speeds):
        if not (math.isfinite(v) and 0.0 < v <= 10.0):
            raise ConfigError(f"speeds.{i}", f"must lie in (0, 10] m/s, got {v} (in {source})")


def with_changes(scene: SceneFile, **changes: object) -> SceneFile:
    """``scene`` with some fields changed (stretch [m], speeds [m/s], acceleration [m/s^2],
    ...), checked as the file's are.

    Raises:
        ConfigError: naming the field.
    """
    return _validated({**scene.model_dump(), **changes}, "the changes to the scene")


def check_start(scene: SceneFile, cfg: ExoConfig) -> np.ndarray:
    """The start posture [rad], checked against the actuation ranges."""
    for j, (v, jc) in enumerate(zip(scene.start_deg, cfg.joints, strict=True)):
        lo, hi = jc.actuation_range_deg
        if not lo <= v <= hi:
            raise ConfigError(
                f"start_deg.{j}", f"{v} deg is outside the actuation range [{lo}, {hi}] deg of {jc.name}"
            )
    return np.radians(np.array(scene.start_deg, float))


def reachable_stretch(
    arm: Arm,
    start: np.ndarray,
    direction: np.ndarray,
    stretch: float,
    accept: Callable[[np.ndarray, float], bool] | None = None,
) -> float:
    """How far [m] (at most ``stretch``) the hand can follow the line from its position at
    ``start`` [rad] along unit ``direction``: the IK with the start as the preferred posture
    stays on the line (:data:`REACH_TOLERANCE`) with every joint inside its actuation range (a
    joint that reaches an end of its range, where it did not start, ends the reach: from there
    the others alone carry the hand, and the plans sit at the range's edge). ``accept(q, s)``:
    a further test of the posture q [rad] at s [m] along the line (the start's at s = 0 too);
    the reach ends where it fails (0 where the start fails)."""
    ik = ReferencePosture(arm, start, iterations=6)
    lower, upper = arm.joints.qmin, arm.joints.qmax
    started_at_end = (start <= lower + RANGE_EDGE) | (start >= upper - RANGE_EDGE)
    x0 = arm.chain.position(start)
    q = start
    done = 0.0
    if accept is not None and not accept(q, 0.0):
        return done
    for s in np.arange(REACH_STEP, stretch + REACH_STEP, REACH_STEP):
        s = min(float(s), stretch)
        q, miss = ik.solve(x0 + s * direction, q)
        at_end = ((q <= lower + RANGE_EDGE) | (q >= upper - RANGE_EDGE)) & ~started_at_end
        if miss > REACH_TOLERANCE or at_end.any() or (accept is not None and not accept(q, s)):
            return done
        done = s
    return done


def joint_motion_per_metre(
    arm: Arm, q: np.ndarray, direction: np.ndarray, jacobian: np.ndarray | None = None
) -> float:
    """|J^+ c| [rad/m]: the joint motion (least-norm) that moves the hand by 1 m along unit
    ``direction`` c at ``q`` [rad]. Large near a singularity along c: the joints then move fast for
    a slow hand, and their damping D and inertia reflect to the hand along c as about
    D |J^+ c|^2 [N s/m] and more mass (docs/simulation.md, "Point 1"). ``jacobian``: the hand's
    translational Jacobian J (3, 4) [m/rad] at q, if known (else the chain's).

    With J of full row rank, :math:`|J^+ c|^2 = c^T (J J^T)^{-1} c`; at a singular J, the
    least-squares solution's norm."""
    jac = arm.chain.kinematics(q).jacobian if jacobian is None else jacobian
    try:
        y = np.linalg.solve(jac @ jac.T, direction)
    except np.linalg.LinAlgError:
        return float(np.linalg.norm(np.linalg.lstsq(jac, direction, rcond=None)[0]))
    return math.sqrt(max(float(direction @ y), 0.0))


def joint_motion_per_metre_rows(rows: list[list[float]], direction: list[float]) -> float:
    """:func:`joint_motion_per_metre` [rad/m] from J's three rows [m/rad] and the unit direction
    c (floats): c^T (J J^T)^-1 c by the 3x3 adjugate (the loop's per-frame figure), or NumPy's
    least squares where J J^T is singular."""
    try:
        y = damped_gram_solve(rows, direction, 0.0)
    except ZeroDivisionError:
        jac, c = np.array(rows), np.array(direction)
        return float(np.linalg.norm(np.linalg.lstsq(jac, c, rcond=None)[0]))
    value = direction[0] * y[0] + direction[1] * y[1] + direction[2] * y[2]
    return math.sqrt(value) if value > 0.0 else 0.0


def scenarios(
    scene: SceneFile,
    arm: Arm,
    cfg: ExoConfig,
    coupling_stiffness: float,
    speeds: list[float] | None = None,
) -> list[Scenario]:
    """One :class:`Scenario` per speed [m/s] (default: the scene's). The user's hand starts
    where it holds the arm still against the band's pull at the start posture (the coupling of
    stiffness ``coupling_stiffness`` [N/m] stretched by pull / K_u) and moves along the band's
    line away from the anchor."""
    start = check_start(scene, cfg)
    if speeds is not None:
        _check_speeds(list(speeds), "speeds")
    band = Band(np.array(scene.anchor, float), scene.band_stiffness, scene.rest_length)
    x0 = arm.chain.position(start)
    away = -band.directions(x0)
    stretch = reachable_stretch(arm, start, away, scene.stretch)
    if stretch <= 0.0:
        raise ConfigError("start_deg", "the arm cannot move the hand away from the anchor from this posture")
    hold = x0 - band.force(x0) / coupling_stiffness  # F_u = -pull at the start
    return [
        Scenario(
            name=scene.name,
            arm=scene.arm,
            band=band,
            start=start,
            path=StretchPath(
                start=hold,
                direction=away,
                stretch=stretch,
                speed=float(v),
                acceleration=scene.acceleration,
                pause=scene.pause,
            ),
            stretch_asked=scene.stretch,
        )
        for v in (scene.speeds if speeds is None else speeds)
    ]


@dataclass
class FollowedPath:
    """The intended motion indexed by the wearer's progress along the stretch, not the clock.

    ``path`` is the motion the scene intends (the user's hand, :class:`StretchPath`); its speed
    may be off from what the wearer does. Called each frame with the frame's aim time t [s] and
    the sensed hand X [m] (the device's, from the sensed angles) sensed at ``t_sensed`` [s], it
    gives the path's (position [m], velocity [m/s], acceleration [m/s^2]) at the path's own time
    that matches the wearer's progress:

    * the progress p [m] along the leg (out: from the hand's start; back: from where it turned)
      is the hand's displacement along the path's direction plus the change of the coupling's
      stretch, (F(X_0) - F(X)) . c / ``coupling_stiffness`` (F: the band's pull; the user's hand
      sits that much ahead of the device's);
    * each leg starts by the clock (the pause is the scene's); while p lies in the leg's cruise
      (past the ramp's distance from either end), the leg's time is the path's time at p,
      carried to t at the path's pace, and the velocity is the wearer's mean pace along the leg
      since its cruise began (once that is a ramp's time long; within ``lock_speed`` and
      1 / ``lock_speed`` times the path's speed): the scene's speed may be off by 15 %, and the
      feedforward of a speed the wearer does not move at (the joints' damping D q') pushes or
      brakes the hand all cruise. Not the speed of the last frames: where the hand rings on a
      stiff wearer, feeding that back forward put energy into the wearer;
    * where p comes within the ramp's distance of the leg's end, or the hand's speed along the
      leg (its displacement over the frames' interval) falls below ``lock_speed`` times the
      path's, the leg's time locks at the ramp's start (or, on the speed, at the time the
      path's ramp has that speed) and runs on by the clock through the turn (or to rest): the
      ramps, position-indexed, would be fed at the wrong time wherever p is off by a few
      millimetres (the ramp is v^2 / (2 a), 4.5 mm at 0.3 m/s and 10 m/s^2).

    Stateful: :meth:`reset` at a run's start."""

    path: StretchPath
    band: Band
    coupling_stiffness: float  # N/m, the wearer's assumed (the parameter file's [user])
    lock_speed: float = 0.5  # [1] of the path's speed
    # the hand given is the wearer's own (a VR tracker on it), not the device's: no coupling
    # stretch to estimate
    tracked: bool = False
    _leg: int = field(default=0, init=False, repr=False)  # 0 out, 1 back, 2 done
    # (t [s], the leg's time [s] then): the leg's time runs on by the clock from there
    _sync: tuple[float, float] | None = field(default=None, init=False, repr=False)
    _locked: bool = field(default=False, init=False, repr=False)
    # the leg's start along the path's direction [m] (the wearer's hand, :meth:`_along`)
    _origin: float | None = field(default=None, init=False, repr=False)
    _home: float = field(default=0.0, init=False, repr=False)  # the out leg's start [m]
    _far: float = field(default=0.0, init=False, repr=False)  # the farthest along [m]: the turn
    # (t_sensed [s], along [m]) of the last call: the speed's other end
    _last: tuple[float, float] | None = field(default=None, init=False, repr=False)
    # (t_sensed [s], progress along the leg [m]) where the leg's cruise began: its mean pace's start
    _cruise: tuple[float, float] | None = field(default=None, init=False, repr=False)

    def reset(self) -> None:
        """Back to a run's start."""
        self._leg, self._sync, self._locked, self._origin = 0, None, False, None
        self._home, self._far, self._last, self._cruise = 0.0, 0.0, None, None

    def _along(self, x: np.ndarray) -> float:
        """The wearer's hand along the path's direction [m] (the coupling's stretch included:
        the band's pull along it [N], ``Band.force``, over the coupling's stiffness), on floats
        (a frame's cost: NumPy's per-call cost outweighs the arithmetic)."""
        c0, c1, c2 = self.path.direction.tolist()
        x0, x1, x2 = x.tolist()
        if self.tracked:  # the wearer's hand itself
            return x0 * c0 + x1 * c1 + x2 * c2
        n0, n1, n2 = self.band.anchor.tolist()
        d0, d1, d2 = n0 - x0, n1 - x1, n2 - x2
        length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        tension = self.band.stiffness * max(length - self.band.rest_length, 0.0)
        pull = tension * (d0 * c0 + d1 * c1 + d2 * c2) / length if length > 0.0 else 0.0
        return x0 * c0 + x1 * c1 + x2 * c2 - pull / self.coupling_stiffness

    def __call__(self, t: float, x: np.ndarray, t_sensed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position [m], velocity [m/s], acceleration [m/s^2]) intended at t [s] for the hand
        X [m] sensed at ``t_sensed`` [s] (class doc)."""
        leg = self.path.leg
        ramp, dur, top = leg.ramp, leg.duration, leg.acceleration * leg.ramp
        near = 0.5 * leg.acceleration * ramp * ramp  # the ramp's distance [m]
        s = self._along(np.asarray(x, float))
        if self._origin is None:
            self._origin = self._home = self._far = s
        speed, cruise = 0.0, None
        if self._last is not None and t_sensed > self._last[0]:
            speed = (s - self._last[1]) / (t_sensed - self._last[0])
        self._last = (t_sensed, s)
        self._far = max(self._far, s)
        if self._sync is None:  # the out leg's start: the scene's pause, by the clock
            self._sync = (self.path.pause, 0.0)
        w = self._sync[1] + (t - self._sync[0])  # the leg's time by the clock [s]
        if self._leg < 2 and w > dur:  # the leg ended by the clock: the next one starts
            self._leg, self._locked = self._leg + 1, False
            self._sync = (self._sync[0] + dur - self._sync[1], 0.0)
            w = t - self._sync[0]
            self._origin = self._far if self._leg == 1 else self._origin
            self._cruise = None
        if self._leg < 2 and not self._locked and w >= ramp:
            sign = 1.0 if self._leg == 0 else -1.0
            assert self._origin is not None
            p = sign * (s - self._origin)  # progress along the leg [m]
            v = sign * speed
            # the leg's length [m]: out, the path's; back, as far as the hand went
            length = self.path.stretch if self._leg == 0 else self._far - self._home
            if p >= length - near:  # the end's ramp
                self._locked, self._sync = True, (t_sensed, dur - ramp + (p - length + near) / top)
            elif v < self.lock_speed * top and p > 0.5 * length:  # slowing down early
                self._locked, self._sync = True, (t_sensed, dur - max(v, 0.0) / leg.acceleration)
            elif p > near:  # cruising: the path's time at p
                self._sync = (t_sensed, ramp + (p - near) / top)
                if self._cruise is None:
                    self._cruise = (t_sensed, p)
                elif t_sensed - self._cruise[0] >= ramp:  # the wearer's mean pace since
                    cruise = (p - self._cruise[1]) / (t_sensed - self._cruise[0])
            w = self._sync[1] + (t - self._sync[0])
        base = self.path.pause + (0.0 if self._leg == 0 else dur if self._leg == 1 else 2.0 * dur)
        out = self.path.motion(base + min(w, dur) if self._leg < 2 else self.path.duration + 1.0)
        if cruise is not None and not out[2].any():  # cruising: at the wearer's own speed
            sign = 1.0 if self._leg == 0 else -1.0
            speed = min(max(cruise, self.lock_speed * top), top / self.lock_speed)
            return out[0], sign * speed * self.path.direction, out[2]
        return out
