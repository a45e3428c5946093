r"""The loop's RK4 step in scalar arithmetic: :func:`exoserve.simulation.run.rk4_step`, faster.

The same classical Runge-Kutta step of (q [rad], q' [rad/s]) at one step's pressures p [kPa],
the user's force at the hand at the stage's fraction s of the step (coupled:
:math:`F_u = K_u (X_u(s) - X) + D_u (\dot X_u(s) - \dot X)` with the user's hand linear over the
step; pushed: :math:`F_u(s)` linear between the step's ends). On a 4-joint arm NumPy's per-call
cost dominates the arithmetic, so the stage's right-hand side (muscle torque, damping,
:math:`J^T F_u`) is formed on Python floats, and Pinocchio makes the two calls a stage needs:
the hand's frame Jacobian (which places the frame) and ABA. The first stage's hand position,
velocity and F_u are the loop's own samples, so the step computes them once.

The figures are :func:`~exoserve.simulation.run.rk4_step`'s to rounding (the order of a few
additions differs): tests/test_simulation.py compares whole runs, within 1e-9.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from exoserve.simulation.dynamics import ArmDynamics

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class ScalarRk4:
    """RK4 steps dt [s] of one arm's dynamics ``dyn`` coupled to a user of stiffness ``ku``
    [N/m] and damping ``du`` [N s/m] (see the module doc); not thread-safe (``dyn``'s ``Data``).

    Per step: :meth:`begin` at (q, q') with the user's hand (or force) at the step's two ends,
    which returns the sample's hand position X [m], velocity dX/dt [m/s] and F_u [N]; then
    :meth:`finish` with the step's pressures, which returns the next (q, q')."""

    def __init__(self, dyn: ArmDynamics, dt: float, ku: float, du: float) -> None:
        self.model, self.data, self.fid = dyn.model, dyn.data, dyn.frame_id
        self.dt, self.ku, self.du, self.damping = float(dt), float(ku), float(du), dyn.damping
        self.r = dyn.r.tolist()
        self.oa, self.ob = dyn._offset[0].tolist(), dyn._offset[1].tolist()
        self.k0a, self.k1a = dyn.k0a.tolist(), dyn.k1a.tolist()
        self.k0b, self.k1b = dyn.k0b.tolist(), dyn.k1b.tolist()
        self.h = dyn.h

    # -- one stage ----------------------------------------------------------------------------
    def _hand(self, q: np.ndarray, v: np.ndarray) -> tuple[list[float], list[float], list[list[float]]]:
        """X [m], dX/dt [m/s] and J's rows [m/rad] at q [rad], v [rad/s]."""
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.fid, _LWA)[:3]
        return self.data.oMf[self.fid].translation.tolist(), (jac @ v).tolist(), jac.tolist()

    def _force(self, x: list[float], xdot: list[float], s: float) -> list[float]:
        if self.pushed:
            f0, df = self.f0, self.df
            return [f0[i] + s * df[i] for i in range(3)]
        xu0, dxu, vu0, dvu, ku, du = self.xu0, self.dxu, self.vu0, self.dvu, self.ku, self.du
        return [
            ku * ((xu0[i] + s * dxu[i]) - x[i]) + du * ((vu0[i] + s * dvu[i]) - xdot[i]) for i in range(3)
        ]

    def _acceleration(
        self,
        q: np.ndarray,
        v: np.ndarray,
        ql: list[float],
        vl: list[float],
        jac: list[list[float]],
        fu: list[float],
    ) -> np.ndarray:
        r, oa, ob, wa, wb, damping = self.r, self.oa, self.ob, self.wa, self.wb, self.damping
        j0, j1, j2 = jac
        f0, f1, f2 = fu
        tau = []
        for j in range(self.h):
            rq = r[j] * ql[j]
            da = oa[j] + rq
            db = ob[j] - rq
            da = da if da > 0.0 else 0.0  # a bundle cannot push (ArmDynamics.lengths_left)
            db = db if db > 0.0 else 0.0
            tau.append(
                wa[j] * da * da + wb[j] * db * db - damping * vl[j] + (j0[j] * f0 + j1[j] * f1 + j2[j] * f2)
            )
        return pin.aba(self.model, self.data, q, v, np.array(tau))

    def _stage(self, ql: list[float], vl: list[float], s: float) -> list[float]:
        q, v = np.array(ql), np.array(vl)
        x, xdot, jac = self._hand(q, v)
        return self._acceleration(q, v, ql, vl, jac=jac, fu=self._force(x, xdot, s)).tolist()

    # -- a step -------------------------------------------------------------------------------
    def begin(
        self, q: np.ndarray, v: np.ndarray, ends: tuple[np.ndarray, ...], pushed: bool
    ) -> tuple[list[float], list[float], list[float]]:
        """Start a step at q [rad], v [rad/s]. ``ends``: coupled, the user's hand (X_u, dX_u/dt)
        [m, m/s] at the step's start and end; pushed, F_u [N] at the start and end. Returns
        (X [m], dX/dt [m/s], F_u [N]) at the step's start."""
        self.pushed = pushed
        if pushed:
            f0, f1 = ends
            self.f0, self.df = f0.tolist(), (f1 - f0).tolist()
        else:
            x0, v0, x1, v1 = ends
            self.xu0, self.dxu, self.vu0, self.dvu = (
                x0.tolist(),
                (x1 - x0).tolist(),
                v0.tolist(),
                (v1 - v0).tolist(),
            )
        self.q, self.v, self.ql, self.vl = q, v, q.tolist(), v.tolist()
        x, xdot, self.jac = self._hand(q, v)
        self.fu = self._force(x, xdot, 0.0)
        return x, xdot, self.fu

    def finish(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The step begun, at pressures p (8,) = (pa, pb) [kPa]: the next (q [rad], v [rad/s])."""
        h, dt = self.h, self.dt
        pl = p.tolist()
        r = self.r
        self.wa = [-r[j] * (self.k0a[j] + self.k1a[j] * pl[j]) for j in range(h)]
        self.wb = [r[j] * (self.k0b[j] + self.k1b[j] * pl[h + j]) for j in range(h)]
        ql, vl = self.ql, self.vl
        a1 = self._acceleration(self.q, self.v, ql, vl, jac=self.jac, fu=self.fu).tolist()
        half = 0.5 * dt
        q2 = [ql[j] + half * vl[j] for j in range(h)]
        v2 = [vl[j] + half * a1[j] for j in range(h)]
        a2 = self._stage(q2, v2, 0.5)
        q3 = [ql[j] + half * v2[j] for j in range(h)]
        v3 = [vl[j] + half * a2[j] for j in range(h)]
        a3 = self._stage(q3, v3, 0.5)
        q4 = [ql[j] + dt * v3[j] for j in range(h)]
        v4 = [vl[j] + dt * a3[j] for j in range(h)]
        a4 = self._stage(q4, v4, 1.0)
        sixth = dt / 6.0
        q_next = [ql[j] + sixth * (vl[j] + 2.0 * v2[j] + 2.0 * v3[j] + v4[j]) for j in range(h)]
        v_next = [vl[j] + sixth * (a1[j] + 2.0 * a2[j] + 2.0 * a3[j] + a4[j]) for j in range(h)]
        return np.array(q_next), np.array(v_next)
