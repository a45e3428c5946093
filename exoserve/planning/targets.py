"""Natural-stiffness targets (model.md §6), validated when built.

Vectors and matrices are in the robot base frame; stiffness in N/m. Each constructor raises
:class:`~exoserve.errors.InvalidTarget` (or :class:`~exoserve.errors.NonFiniteInput`) before
any solve when the target makes no sense.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exoserve.errors import InvalidTarget, NonFiniteInput, ShapeError
from exoserve.stiffness.compliance import unit_direction
from exoserve.stiffness.joint_space import ALONG

# A symmetric target may differ from its transpose by this much (relative to its largest entry).
SYMMETRY_TOLERANCE = 1e-9
# Largest ratio of a matrix target's largest to smallest eigenvalue.
MAX_CONDITION = 1e12


def _vector3(v: object, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ShapeError(f"{name} must be a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise NonFiniteInput(f"{name} contains NaN or Infinity")
    return a


def _stiffness(k: object, name: str = "stiffness") -> float:
    try:
        value = float(k)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InvalidTarget(f"{name} must be a number in N/m, got {k!r}") from None
    if not np.isfinite(value):
        raise NonFiniteInput(f"{name} must be finite, got {value}")
    if value <= 0.0:
        raise InvalidTarget(f"{name} must be positive (N/m), got {value}")
    return value


def _along(value: object) -> str:
    if value not in ALONG:
        raise InvalidTarget(f"along must be one of {list(ALONG)}, got {value!r}")
    return str(value)


@dataclass(frozen=True)
class DirectionTarget:
    """Stiffness ``stiffness`` [N/m] along ``direction``.

    ``along="force"`` (default): the stiffness a force-controlled push along c meets,
    1/(c^T Bc c); ``"motion"``: the force per metre along c when the hand is moved along c,
    c^T Kc c (larger or equal, docs/model.md §5c).
    """

    direction: np.ndarray
    stiffness: float
    along: str = "force"

    def __post_init__(self) -> None:
        object.__setattr__(self, "direction", unit_direction(_vector3(self.direction, "direction")))
        object.__setattr__(self, "stiffness", _stiffness(self.stiffness))
        object.__setattr__(self, "along", _along(self.along))


_ZERO_LENGTH = "anchor - hand position (the band has zero length)"  # the error's name


@dataclass(frozen=True)
class BandTarget:
    """A rubber band from the hand to ``anchor`` [m], of stiffness ``stiffness`` [N/m] (eq. 53).

    With ``rest_length`` [m] the band also pulls: F = k max(0, l - rest_length) toward the
    anchor (l the band length), a force the device renders (it enters the torque command).
    ``along`` as for :class:`DirectionTarget`.
    """

    anchor: np.ndarray
    stiffness: float
    rest_length: float | None = None
    along: str = "force"

    def __post_init__(self) -> None:
        object.__setattr__(self, "anchor", _vector3(self.anchor, "anchor"))
        object.__setattr__(self, "stiffness", _stiffness(self.stiffness))
        object.__setattr__(self, "along", _along(self.along))
        if self.rest_length is not None:
            try:
                rest = float(self.rest_length)
            except (TypeError, ValueError):
                raise InvalidTarget(f"rest_length must be a number in m, got {self.rest_length!r}") from None
            if not np.isfinite(rest):
                raise NonFiniteInput("rest_length must be finite")
            if rest < 0.0:
                raise InvalidTarget(f"rest_length must be at least 0 m, got {rest}")
            object.__setattr__(self, "rest_length", rest)

    def direction_from(self, hand: np.ndarray) -> np.ndarray:
        """Unit vector from the hand position [m] to the anchor."""
        return unit_direction(self.anchor - hand, _ZERO_LENGTH)

    def pull(self, hand: np.ndarray) -> np.ndarray | None:
        """The band's pull on the hand [N] at hand position [m]: k max(0, l - rest) toward the
        anchor; None without a rest length."""
        return self.pull_and_direction(hand)[0]

    def pull_and_direction(self, hand: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """(:meth:`pull` [N], :meth:`direction_from` [-]) at hand position [m], the direction
        computed once."""
        d = self.anchor - hand  # once for the direction and the length
        c = unit_direction(d, _ZERO_LENGTH)
        if self.rest_length is None:
            return None, c
        length = float(np.linalg.norm(d))
        return self.stiffness * max(0.0, length - self.rest_length) * c, c


@dataclass(frozen=True)
class MatrixTarget:
    """A full 3x3 Cartesian stiffness [N/m], symmetric positive definite."""

    stiffness: np.ndarray

    def __post_init__(self) -> None:
        k = np.asarray(self.stiffness, dtype=float)
        if k.shape != (3, 3):
            raise ShapeError(f"stiffness matrix must be 3x3, got shape {k.shape}")
        if not np.all(np.isfinite(k)):
            raise NonFiniteInput("stiffness matrix contains NaN or Infinity")
        scale = float(np.max(np.abs(k)))
        if np.max(np.abs(k - k.T)) > SYMMETRY_TOLERANCE * max(scale, 1.0):
            raise InvalidTarget("stiffness matrix must be symmetric (K[i][j] == K[j][i])")
        k = 0.5 * k + 0.5 * k.T  # halves first: no overflow near the float maximum
        try:
            lam = np.linalg.eigvalsh(k)
        except np.linalg.LinAlgError:
            lam = np.array([np.nan, np.nan, np.nan])
        if not np.all(np.isfinite(lam)):
            raise InvalidTarget("stiffness matrix entries are too large to decompose; use N/m values")
        if lam[0] > 0.0 and lam[-1] > MAX_CONDITION * lam[0]:
            raise InvalidTarget(
                f"stiffness matrix is too ill-conditioned (eigenvalues {lam[0]:.3g} .. "
                f"{lam[-1]:.3g} N/m, ratio above {MAX_CONDITION:.0e})"
            )
        if lam[0] <= 0.0:
            raise InvalidTarget(
                f"stiffness matrix must be positive definite; its smallest eigenvalue is {lam[0]:.6g} N/m"
            )
        object.__setattr__(self, "stiffness", k)

    @property
    def compliance(self) -> np.ndarray:
        """The target compliance K^-1 [m/N]."""
        return np.linalg.inv(self.stiffness)


@dataclass(frozen=True)
class MinStiffnessTarget:
    """Lower bounds: stiffness along each ``directions[j]`` at least ``stiffness[j]`` [N/m],
    with the secondary objective (least pressure) deciding the rest."""

    directions: np.ndarray
    stiffness: np.ndarray

    def __post_init__(self) -> None:
        d = np.asarray(self.directions, dtype=float)
        if d.ndim != 2 or d.shape[1] != 3 or d.shape[0] < 1:
            raise ShapeError(f"directions must be a non-empty list of 3-vectors, got shape {d.shape}")
        k = np.asarray(self.stiffness, dtype=float).reshape(-1)
        if k.shape[0] != d.shape[0]:
            raise ShapeError(f"{d.shape[0]} directions but {k.shape[0]} stiffness values")
        if not (np.all(np.isfinite(d)) and np.all(np.isfinite(k))):
            raise NonFiniteInput("directions or stiffness contain NaN or Infinity")
        units = np.array([unit_direction(row, f"directions[{i}]") for i, row in enumerate(d)])
        ks = np.array([_stiffness(v, f"stiffness[{i}]") for i, v in enumerate(k)])
        object.__setattr__(self, "directions", units)
        object.__setattr__(self, "stiffness", ks)


Target = DirectionTarget | BandTarget | MatrixTarget | MinStiffnessTarget
