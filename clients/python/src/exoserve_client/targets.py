"""Typed targets (what the hand should feel) and array-like vectors."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Literal, NotRequired, TypedDict

from exoserve_client.errors import ArgumentError

Along = Literal["force", "motion"]


class DirectionTarget(TypedDict):
    kind: Literal["direction"]
    direction: list[float]
    stiffness: float
    along: NotRequired[Along]


class BandTarget(TypedDict):
    kind: Literal["band"]
    anchor: list[float]
    stiffness: float
    rest_length: NotRequired[float]
    along: NotRequired[Along]


class MatrixTarget(TypedDict):
    kind: Literal["matrix"]
    stiffness: list[list[float]]


class MinStiffnessTarget(TypedDict):
    kind: Literal["min_stiffness"]
    directions: list[list[float]]
    stiffness: list[float]


Target = DirectionTarget | BandTarget | MatrixTarget | MinStiffnessTarget


def number(value: float, name: str = "value") -> float:
    """A number as a Python float. A string or a boolean is no number here (``float("1")`` and
    ``float(True)`` would send 1.0, where the service refuses both): ArgumentError, as for
    anything else float() cannot take. NaN and Infinity are kept (the service names them)."""
    if isinstance(value, str | bytes | bool) or type(value).__name__ in ("bool_", "str_", "bytes_"):
        raise ArgumentError(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ArgumentError(f"{name} must be a number, got {value!r}") from None


def vector(values: Iterable[float], n: int | None = None, name: str = "vector") -> list[float]:
    """Any array-like of numbers (list, tuple, a NumPy array of a numeric dtype) as a list of
    Python floats; ``n``: the length it must have. Strings and booleans are refused (a string
    is iterable: "1111" would have been q = [1, 1, 1, 1]). NaN and Infinity are kept: the
    service refuses them with a detail saying which field."""
    if isinstance(values, str | bytes):
        raise ArgumentError(f"{name} must be numbers (a list, a tuple or an array), got {values!r}")
    try:
        items = values.tolist() if hasattr(values, "tolist") else list(values)
        out = [number(v, name) for v in items]
    except ArgumentError:
        raise ArgumentError(f"{name} must be numbers (a list, a tuple or an array), got {values!r}") from None
    except (TypeError, ValueError):
        raise ArgumentError(f"{name} must be numbers (a list, a tuple or an array), got {values!r}") from None
    if n is not None and len(out) != n:
        raise ArgumentError(f"{name} must have {n} numbers, got {len(out)}")
    return out


def direction(vector_: Iterable[float], stiffness: float, along: Along = "force") -> DirectionTarget:
    """``stiffness`` [N/m] along a direction (pushed along it: ``force``; moved: ``motion``)."""
    return {
        "kind": "direction",
        "direction": vector(vector_, 3, "direction"),
        "stiffness": number(stiffness, "stiffness"),
        "along": along,
    }


def band(
    anchor: Iterable[float], stiffness: float, rest_length: float | None = None, along: Along = "force"
) -> BandTarget:
    """A rubber band of ``stiffness`` [N/m] from the hand to ``anchor`` [m]; with
    ``rest_length`` [m] it also pulls."""
    out: BandTarget = {
        "kind": "band",
        "anchor": vector(anchor, 3, "anchor"),
        "stiffness": number(stiffness, "stiffness"),
        "along": along,
    }
    if rest_length is not None:
        out["rest_length"] = number(rest_length, "rest_length")
    return out


def matrix(stiffness: Sequence[Iterable[float]]) -> MatrixTarget:
    """A full 3x3 Cartesian stiffness [N/m]."""
    rows = stiffness.tolist() if hasattr(stiffness, "tolist") else list(stiffness)
    return {"kind": "matrix", "stiffness": [vector(r, 3, "stiffness row") for r in rows]}


def min_stiffness(directions: Sequence[Iterable[float]], stiffness: Iterable[float]) -> MinStiffnessTarget:
    """At least ``stiffness[j]`` [N/m] along each ``directions[j]``, least pressure."""
    rows = directions.tolist() if hasattr(directions, "tolist") else list(directions)
    return {
        "kind": "min_stiffness",
        "directions": [vector(d, 3, "direction") for d in rows],
        "stiffness": vector(stiffness),
    }


__all__ = ["Target", "band", "direction", "matrix", "min_stiffness", "number", "vector"]


def render(
    qd: Iterable[float] | None = None,
    hand_velocity: Iterable[float] | None = None,
    hand_acceleration: Iterable[float] | None = None,
    intent_t: float | None = None,
    injected_energy: float | None = None,
    posture: Iterable[float] | None = None,
    restart: bool = False,
) -> dict:
    """A stream message's ``render`` part (``Stream.plan(..., render=render(...))``): plan in the
    arm's rendering session. ``qd``: joint velocities [rad/s] (default: the service estimates
    them from the messages' q and t); ``hand_velocity`` [m/s], ``hand_acceleration`` [m/s^2]:
    the intended hand motion at ``intent_t`` [s] (default the message's t), in the message's
    frame; ``injected_energy`` [J]: the energy put into the user beyond the ideal band's, where
    measured; ``posture`` [rad]: the redundant joint's reference, read when the session opens;
    ``restart``: open it anew. Unset options are left out."""
    part: dict = {}
    if qd is not None:
        part["qd"] = vector(qd, 4, "qd")
    if hand_velocity is not None:
        part["hand_velocity"] = vector(hand_velocity, 3, "hand_velocity")
    if hand_acceleration is not None:
        part["hand_acceleration"] = vector(hand_acceleration, 3, "hand_acceleration")
    if intent_t is not None:
        part["intent_t"] = number(intent_t, "intent_t")
    if injected_energy is not None:
        part["injected_energy"] = number(injected_energy, "injected_energy")
    if posture is not None:
        part["posture"] = vector(posture, 4, "posture")
    if restart:
        part["restart"] = True
    return part
