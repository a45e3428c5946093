r"""The joint-space static stiffness K = diag(Kq) + H and the compliances it gives (docs/model.md §5b).

At fixed pressures the arm is in static equilibrium where the muscles' torques balance gravity
and the hand load. Linearising that equilibrium gives the joint-space stiffness

.. math::

    K = \mathrm{diag}(K_q) + H, \qquad
    H = \frac{\partial G}{\partial q} + \frac{\partial (J^T F_{dev})}{\partial q} \quad [N\,m/rad]

(``full`` model; H = 0 is the paper's ``joints`` model). The hand's Cartesian compliance is
:math:`B_c = J K^{-1} J^T` [m/N] only where K is positive definite; elsewhere the equilibrium
is unstable and no stiffness is reported.

The planner treats D = diag(Kq) as its variables (each :math:`D_i` in the joint's reachable
interval) with H fixed by the pose and the torque command. For a unit direction c and
:math:`w = J^T c`:

* compliance along c (a push along c, force-controlled hand):
  :math:`\varphi(D) = w^T (D + H)^{-1} w` [m/N], convex and non-increasing in D on the stable set;
  with :math:`y = (D + H)^{-1} w`: :math:`\partial\varphi/\partial D_i = -y_i^2`,
  :math:`\partial^2\varphi/\partial D_i \partial D_j = 2 y_i y_j [(D+H)^{-1}]_{ij}`;
* stiffness along c under an imposed motion along c: :math:`\psi(D) = c^T K_c c` [N/m], concave
  and non-decreasing in D; with :math:`z = K_c c`, :math:`u = (D+H)^{-1} J^T z`:
  :math:`\partial\psi/\partial D_i = u_i^2`.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import numpy as np
from scipy.linalg.lapack import dposv as _posv
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs
from scipy.linalg.lapack import dsyevr as _syevr
from scipy.linalg.lapack import dtrtrs as _trtrs

_EYE = {n: np.asfortranarray(np.eye(n)) for n in range(1, 9)}
_EYE_C = {n: np.eye(n) for n in range(1, 9)}

StiffnessModel = Literal["full", "joints"]
STIFFNESS_MODELS: tuple[StiffnessModel, ...] = ("full", "joints")
Along = Literal["force", "motion"]
ALONG: tuple[Along, ...] = ("force", "motion")


class Coupling(NamedTuple):
    """The fixed part H of the joint-space stiffness at one pose and torque command.

    Attributes:
        gravity: (h, h) dG/dq [N m/rad] (zero in the ``joints`` model).
        load: (h, h) d(J^T F_dev)/dq [N m/rad] for the hand force F_dev (zero in ``joints``).
        total: gravity + load [N m/rad].
    """

    gravity: np.ndarray
    load: np.ndarray
    total: np.ndarray


def coupling(gravity: np.ndarray, load: np.ndarray, model: StiffnessModel) -> Coupling:
    """H for ``model``: both terms for ``full``, zeros for ``joints`` (shapes (h, h), N m/rad)."""
    if model == "joints":
        zero = np.zeros_like(gravity)
        return Coupling(zero, zero, zero)
    return Coupling(gravity, load, gravity + load)


class JointSpaceState(NamedTuple):
    """K = diag(Kq) + H at given joint stiffnesses, and whether the equilibrium is stable.

    Attributes:
        stiffness: (h, h) K [N m/rad].
        min_eigenvalue: the smallest eigenvalue of K [N m/rad] (> 0: stable).
        stable: K is positive definite (by a Cholesky factorisation).
        compliance: (3, 3) Bc = J K^-1 J^T [m/N] when stable, else None.
    """

    stiffness: np.ndarray
    min_eigenvalue: float
    stable: bool
    compliance: np.ndarray | None


def _factor(d: np.ndarray, h: np.ndarray, margin: float = 0.0) -> np.ndarray | None:
    """Lower Cholesky factor of diag(d - margin) + H, or None where it is not positive definite
    (LAPACK's dpotrf: a 4x4 factor costs about a microsecond, a third of numpy.linalg's)."""
    m = h.copy()
    m.flat[:: m.shape[0] + 1] += d - margin if margin else d
    chol, info = _potrf(m, lower=1, clean=0)
    # (dpotrf passes a NaN pivot: a NaN D was "stable"; the factor's trace is NaN then)
    return chol if info == 0 and math.isfinite(chol.trace()) else None


def joint_space_state(jacobian: np.ndarray, kq: np.ndarray, h: np.ndarray) -> JointSpaceState:
    """K, its smallest eigenvalue, stability and Bc from J (3, n) [m/rad], Kq (n,) [N m/rad] and
    H (n, n) [N m/rad]."""
    k = h.copy()
    k.flat[:: k.shape[0] + 1] += kq
    lam = float(_syevr(k, compute_v=0, range="I", il=1, iu=1)[0][0])  # the smallest eigenvalue
    chol, info = _potrf(k, lower=1, clean=0)
    if info != 0 or not lam > 0.0:
        return JointSpaceState(k, lam, False, None)
    # L^-1 J^T; J^T as its own Fortran-ordered array (a transposed view costs LAPACK's wrapper
    # some 100 us of copying, a contiguous one 4 us)
    half = _trtrs(chol, np.array(jacobian.T, order="F"), lower=1)[0]
    # half^T half: NumPy computes a product with its own transpose by BLAS syrk, exactly symmetric
    return JointSpaceState(k, lam, True, half.T @ half)


def is_stable(d: np.ndarray, h: np.ndarray, margin: float = 0.0) -> bool:
    """Whether diag(d) + H - margin I is positive definite (d, margin in N m/rad)."""
    return _factor(d, h, margin) is not None


def are_stable(d: np.ndarray, h: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """:func:`is_stable` of N points at once (d (N, n), H (N, n, n) [N m/rad]): whether each
    diag(d) + H - margin I is positive definite, by a Cholesky factorisation on the batch (the
    same test as LAPACK's: every pivot positive; NaN fails)."""
    return _positive_definite(h + (d - margin)[:, :, None] * _EYE_C[d.shape[1]])


def _positive_definite(m: np.ndarray) -> np.ndarray:
    """(N,) whether each symmetric m[i] (N, n, n) is positive definite: a Cholesky
    factorisation on the batch, every pivot positive (NaN fails)."""
    n = m.shape[1]
    chol = np.zeros_like(m)
    ok = np.ones(m.shape[0], bool)
    for j in range(n):
        row = chol[:, j, :j]
        s = m[:, j, j] - np.einsum("ni,ni->n", row, row)
        ok &= s > 0.0
        pivot = np.sqrt(np.where(s > 0.0, s, 1.0))
        chol[:, j, j] = pivot
        if j + 1 < n:
            below = m[:, j + 1 :, j] - np.einsum("nik,nk->ni", chol[:, j + 1 :, :j], row)
            chol[:, j + 1 :, j] = below / pivot[:, None]
    return ok


def compliance_along(d: np.ndarray, h: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(phi [m/N], y [rad/N], (D + H)^-1) for w = J^T c [m/rad], D = diag(d) [N m/rad]; the
    caller has checked stability."""
    chol = _factor(d, h)
    if chol is None:
        raise np.linalg.LinAlgError("D + H is not positive definite")
    y = _potrs(chol, w, lower=1)[0]
    inv = _potrs(chol, _EYE[w.size], lower=1)[0]  # the full inverse in one triangular solve pair
    return float(w @ y), y, inv


def compliance_only(d: np.ndarray, h: np.ndarray, w: np.ndarray) -> float:
    """phi = w^T (D + H)^-1 w [m/N], or +inf where D + H is not positive definite (one LAPACK
    dposv: factor and solve)."""
    m = h.copy()
    m.flat[:: m.shape[0] + 1] += d
    _, y, info = _posv(m, w, lower=1, overwrite_a=1)
    if info != 0:
        return float("inf")
    return float(w @ y)


def motion_stiffness_along(
    d: np.ndarray, h: np.ndarray, jacobian: np.ndarray, c: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray]:
    """psi = c^T Kc c [N/m] at D = diag(d) (stable), its gradient u^2 and its Hessian
    -2 (u u^T o Q) in D, Q = M^-1 - M^-1 J^T Bc^-1 J M^-1 (positive semi-definite, so psi is
    concave)."""
    inv = np.linalg.inv(h + np.diag(d))
    pj = inv @ jacobian.T
    bc = jacobian @ pj
    z = np.linalg.solve(bc, c)
    u = pj @ z
    q_mat = inv - pj @ np.linalg.solve(bc, pj.T)
    return float(c @ z), u * u, -2.0 * np.outer(u, u) * q_mat


def compliances_along(d: np.ndarray, h: np.ndarray, w: np.ndarray) -> np.ndarray:
    """phi = w^T (D + H)^-1 w [m/N] for N points at once (d, w: (N, n); h: (N, n, n)); +inf
    where D + H is not positive definite. A batched Cholesky test and one batched solve."""
    m = h + d[:, :, None] * _EYE_C[d.shape[1]]
    stable = _positive_definite(m)
    out = np.full(d.shape[0], np.inf)
    if stable.any():
        y = np.linalg.solve(m[stable], w[stable][:, :, None])[:, :, 0]
        out[stable] = np.einsum("ni,ni->n", w[stable], y)
    return out


def joint_space_states(
    jacobian: np.ndarray, kq: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For N points at once (J (N, 3, n) [m/rad], Kq (N, n), H (N, n, n) [N m/rad]): K,
    its smallest eigenvalues (N,) and Bc (N, 3, 3) [m/N], NaN where K is not positive definite
    (the batched :func:`joint_space_state`)."""
    k = h + kq[:, :, None] * np.eye(kq.shape[1])
    lam = np.linalg.eigvalsh(k)[:, 0]
    bc = np.full((kq.shape[0], 3, 3), np.nan)
    stable = lam > 0.0
    if stable.any():
        half = np.linalg.solve(k[stable], np.swapaxes(jacobian[stable], 1, 2))  # K^-1 J^T
        b = jacobian[stable] @ half
        bc[stable] = 0.5 * (b + np.swapaxes(b, 1, 2))
    return k, lam, bc
