"""Typed errors of exoserve: one root class, children that carry what a caller needs to fix input.

The HTTP layer maps every :class:`InputError` to a 4xx answer whose ``detail`` is ``str(error)``.
"""

from __future__ import annotations


class ExoserveError(Exception):
    """Root of every error raised by exoserve."""


class ConfigError(ExoserveError):
    """A parameter file is malformed or breaks a physical constraint.

    Attributes:
        field: dotted path of the offending field, e.g. ``joints.2.pulley_radius``.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


class InputError(ExoserveError, ValueError):
    """Input to a model or planner call is invalid (the HTTP layer answers 4xx)."""


class UnknownArm(InputError):
    def __init__(self, arm: str, arms: list[str]) -> None:
        self.arm, self.arms = arm, arms
        super().__init__(f"unknown arm {arm!r}; use one of {arms}")


class FrameNotFound(InputError):
    def __init__(self, name: str, frames: list[str]) -> None:
        self.name, self.frames = name, frames
        shown = frames if len(frames) <= 20 else frames[:20] + ["..."]
        super().__init__(f"frame {name!r} not in the model; frames: {shown}")


class ShapeError(InputError):
    """An array has the wrong length or shape."""


class NonFiniteInput(InputError):
    """An input contains NaN or +-Infinity."""


class AngleOutOfRange(InputError):
    """A joint angle outside a range. Attributes: joint (name), index, q [rad], qmin, qmax [rad]."""

    kind = "range"
    consequence = ""

    def __init__(self, joint: str, index: int, q: float, qmin: float, qmax: float) -> None:
        self.joint, self.index, self.q, self.qmin, self.qmax = joint, index, q, qmin, qmax
        super().__init__(
            f"q[{index}] = {q:.6g} rad ({joint}) is outside its {self.kind} "
            f"[{qmin:.6g}, {qmax:.6g}] rad{self.consequence}"
        )


class OutOfActuationRange(AngleOutOfRange):
    """A joint angle outside the range its muscles can hold (model.md §3)."""

    kind = "actuation range"
    consequence = "; the muscles cannot hold it there"


class OutOfJointLimits(AngleOutOfRange):
    """A joint angle outside the URDF joint limits."""

    kind = "joint limits"


class SingularConfiguration(InputError):
    """The arm's Cartesian compliance is singular at q (e.g. the stretched arm, q3 = 0)."""


class InvalidTarget(InputError):
    """A stiffness target is malformed: zero direction, negative stiffness, non-SPD matrix..."""


class InvalidPressure(InputError):
    """A pressure is outside the supply range."""


def require_matplotlib():
    """matplotlib.pyplot on the Agg backend, or an InputError saying how to get it (figures
    are an optional extra: the service does not need them)."""
    try:
        import matplotlib
    except ImportError:
        raise InputError(
            "figures need matplotlib: pip install 'exoserve[figures]', or pass --no-figures"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
