r"""The loop's RK4 step in scalar arithmetic: :func:`exoserve.simulation.run.rk4_step`, faster.

The same classical Runge-Kutta step of (q [rad], q' [rad/s]) at one step's pressures p [kPa],
the user's force at the hand at the stage's fraction s of the step (coupled:
:math:`F_u = K_u (X_u(s) - X) + D_u (\dot X_u(s) - \dot X)` with the user's hand linear over the
step; pushed: :math:`F_u(s)` linear between the step's ends). On a 4-joint arm NumPy's per-call
cost dominates the arithmetic, so the state stays in Python lists of floats and the stage's
right-hand side (muscle torque, damping, :math:`\dot X = J q'`, :math:`J^T F_u`) is formed on
floats. Pinocchio makes the two calls a stage needs: the hand's frame Jacobian (which places the
frame; its position is read through a reference held into ``Data``, not a copy) and ABA. The
first stage's hand position, velocity and F_u are the loop's own samples, so the step computes
them once.

The figures are :func:`~exoserve.simulation.run.rk4_step`'s to rounding (the order of a few
additions differs): tests/test_simulation.py compares whole runs, within 1e-9.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from exoserve.simulation.dynamics import ArmDynamics
from exoserve.simulation.valves import Valves

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

Floats = list[float]
JOINTS = 4  # the joints of an arm the scalar step is written for


class ScalarRk4:
    """RK4 steps dt [s] of a 4-joint arm's dynamics ``dyn`` coupled to a user of stiffness
    ``ku`` [N/m] and damping ``du`` [N s/m] (see the module doc); not thread-safe (``dyn``'s
    ``Data``). The stage is written out for the 4 joints (a loop over them costs twice as much
    in Python); :data:`JOINTS` says so, and the loop falls back to the NumPy step elsewhere.

    Per step: :meth:`begin` at (q, q') with the user's hand (or force) at the step's two ends,
    which returns the sample's hand position X [m], velocity dX/dt [m/s] and F_u [N]; then
    :meth:`finish` with the step's pressures, which returns the next (q, q'). Every argument and
    result is a list of floats."""

    def __init__(self, dyn: ArmDynamics, dt: float, ku: float, du: float) -> None:
        if dyn.h != JOINTS:
            raise ValueError(f"the scalar RK4 step is written for {JOINTS} joints, the arm has {dyn.h}")
        self.model, self.data, self.fid = dyn.model, dyn.data, dyn.frame_id
        self.placement = dyn.data.oMf[dyn.frame_id]  # a reference into Data: the frame as placed
        # its translation [m], an array over Data's own memory (each computeFrameJacobian writes
        # it): reading it costs a sixth of building the translation anew from the placement
        self.position = self.placement.translation
        self.dt, self.ku, self.du, self.damping = float(dt), float(ku), float(du), dyn.damping
        self.r = tuple(dyn.r.tolist())
        self.oa = tuple(dyn._offset[0].tolist())
        self.ob = tuple(dyn._offset[1].tolist())
        self.k0a, self.k1a = dyn.k0a.tolist(), dyn.k1a.tolist()
        self.k0b, self.k1b = dyn.k0b.tolist(), dyn.k1b.tolist()
        self.w: tuple[float, ...] = (0.0,) * 8  # tau_m's weights -r k_a(p), r k_b(p) [N m/m^2]
        self.p: Floats = []  # the pressures [kPa] of those weights
        self.pushed = False
        self.user: tuple[Floats, Floats, Floats, Floats] = ([0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3)
        self.q: Floats = []
        self.v: Floats = []
        # The arrays Pinocchio reads, written in place (a quarter of a new array's cost from a
        # list): the step's start q (begin's, read again by finish's first ABA), the later
        # stages' q, and each ABA's q' and torque.
        self.qa, self._qs = np.zeros(JOINTS), np.zeros(JOINTS)
        self._va, self._ta = np.zeros(JOINTS), np.zeros(JOINTS)
        self.jac: list[Floats] = []
        self.fu: Floats = []

    # -- one stage ----------------------------------------------------------------------------
    def _hand(self, q: Floats, v: Floats, user: tuple[Floats, ...]) -> tuple[Floats, Floats]:
        """At q [rad], v [rad/s] with the user's ``user`` at the stage (:meth:`_user_at`): X [m]
        and dX/dt [m/s]; keeps q as an array (``qa``), J's rows [m/rad] (``jac``) and F_u [N]
        (``fu``) for the stage."""
        qa = self.qa
        qa[0], qa[1], qa[2], qa[3] = q
        self.jac = jac = pin.computeFrameJacobian(self.model, self.data, qa, self.fid, _LWA)[:3].tolist()
        x = self.position.tolist()
        self.fu, xd = self._force(jac, x, v, user)
        return x, xd

    def _force(
        self, jac: list[Floats], x: Floats, v: Floats, user: tuple[Floats, ...]
    ) -> tuple[Floats, Floats]:
        """F_u [N] and dX/dt [m/s] at the hand X [m] of J's rows ``jac`` [m/rad], velocities v
        [rad/s], with the user's ``user`` at the stage (:meth:`_user_at`)."""
        j0, j1, j2 = jac[0], jac[1], jac[2]
        v0, v1, v2, v3 = v
        xd0 = j0[0] * v0 + j0[1] * v1 + j0[2] * v2 + j0[3] * v3
        xd1 = j1[0] * v0 + j1[1] * v1 + j1[2] * v2 + j1[3] * v3
        xd2 = j2[0] * v0 + j2[1] * v1 + j2[2] * v2 + j2[3] * v3
        if self.pushed:  # F_u itself
            return user[0], [xd0, xd1, xd2]
        (u0, u1, u2), (w0, w1, w2) = user  # the user's hand X_u [m] and dX_u/dt [m/s]
        ku, du = self.ku, self.du
        fu = [
            ku * (u0 - x[0]) + du * (w0 - xd0),
            ku * (u1 - x[1]) + du * (w1 - xd1),
            ku * (u2 - x[2]) + du * (w2 - xd2),
        ]
        return fu, [xd0, xd1, xd2]

    def _user_at(self, s: float) -> tuple[Floats, ...]:
        """The user at the step's fraction s: coupled, (X_u [m], dX_u/dt [m/s]); pushed, (F_u [N],)."""
        a, b, c, d = self.user
        if self.pushed:  # a, b: F_u at the step's start, its change over the step
            return ([a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]],)
        # a, b: X_u and its change; c, d: dX_u/dt and its change
        return [a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]], [
            c[0] + s * d[0],
            c[1] + s * d[1],
            c[2] + s * d[2],
        ]

    def _acceleration(self, qa: np.ndarray, q: Floats, v: Floats, jac: list[Floats], fu: Floats) -> Floats:
        """q'' [rad/s^2] by ABA under tau_m(q, p) - D v + J^T F_u (a bundle cannot push: its
        length left is held at 0, ArmDynamics.lengths_left); qa: q as an array."""
        j0, j1, j2 = jac[0], jac[1], jac[2]
        f0, f1, f2 = fu
        q0, q1, q2, q3 = q
        v0, v1, v2, v3 = v
        r0, r1, r2, r3 = self.r
        oa0, oa1, oa2, oa3 = self.oa
        ob0, ob1, ob2, ob3 = self.ob
        wa0, wa1, wa2, wa3, wb0, wb1, wb2, wb3 = self.w
        damping = self.damping
        rq = r0 * q0
        da, db = oa0 + rq, ob0 - rq
        da, db = (da if da > 0.0 else 0.0), (db if db > 0.0 else 0.0)
        t0 = wa0 * da * da + wb0 * db * db - damping * v0 + (j0[0] * f0 + j1[0] * f1 + j2[0] * f2)
        rq = r1 * q1
        da, db = oa1 + rq, ob1 - rq
        da, db = (da if da > 0.0 else 0.0), (db if db > 0.0 else 0.0)
        t1 = wa1 * da * da + wb1 * db * db - damping * v1 + (j0[1] * f0 + j1[1] * f1 + j2[1] * f2)
        rq = r2 * q2
        da, db = oa2 + rq, ob2 - rq
        da, db = (da if da > 0.0 else 0.0), (db if db > 0.0 else 0.0)
        t2 = wa2 * da * da + wb2 * db * db - damping * v2 + (j0[2] * f0 + j1[2] * f1 + j2[2] * f2)
        rq = r3 * q3
        da, db = oa3 + rq, ob3 - rq
        da, db = (da if da > 0.0 else 0.0), (db if db > 0.0 else 0.0)
        t3 = wa3 * da * da + wb3 * db * db - damping * v3 + (j0[3] * f0 + j1[3] * f1 + j2[3] * f2)
        va, ta = self._va, self._ta
        va[0], va[1], va[2], va[3] = v
        ta[0], ta[1], ta[2], ta[3] = t0, t1, t2, t3
        return pin.aba(self.model, self.data, qa, va, ta).tolist()  # type: ignore[no-any-return]

    def _stage(self, q: Floats, v: Floats, user: tuple[Floats, ...]) -> Floats:
        """q'' [rad/s^2] at q [rad], v [rad/s] with the user's ``user`` (:meth:`_user_at`)."""
        qa = self._qs
        qa[0], qa[1], qa[2], qa[3] = q
        jac = pin.computeFrameJacobian(self.model, self.data, qa, self.fid, _LWA)[:3].tolist()
        fu, _ = self._force(jac, self.position.tolist(), v, user)
        return self._acceleration(qa, q, v, jac, fu)

    # -- a step -------------------------------------------------------------------------------
    def begin(
        self, q: Floats, v: Floats, user: tuple[Floats, ...], pushed: bool
    ) -> tuple[Floats, Floats, Floats]:
        """Start a step at q [rad], v [rad/s]. ``user``: coupled, the user's hand (X_u(0),
        X_u(dt), dX_u/dt(0), dX_u/dt(dt)) [m, m/s] at the step's start and end; pushed, F_u
        [N] at the start and end. Returns (X [m], dX/dt [m/s], F_u [N]) at the step's start."""
        self.pushed = pushed
        if pushed:
            f0, f1 = user
            self.user = (f0, [f1[0] - f0[0], f1[1] - f0[1], f1[2] - f0[2]], f0, f0)
        else:
            x0, x1, v0, v1 = user
            self.user = (
                x0,
                [x1[0] - x0[0], x1[1] - x0[1], x1[2] - x0[2]],
                v0,
                [v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2]],
            )
        self.q, self.v = q, v
        x, xd = self._hand(q, v, self._user_at(0.0))
        return x, xd, self.fu

    def finish(self, p: Floats) -> tuple[Floats, Floats]:
        """The step begun, at pressures p (8,) = (pa, pb) [kPa]: the next (q [rad], v [rad/s])."""
        dt = self.dt
        if p != self.p:  # held pressures keep their weights (written out: JOINTS is 4)
            r0, r1, r2, r3 = self.r
            a0, a1, a2, a3 = self.k0a
            c0, c1, c2, c3 = self.k1a
            e0, e1, e2, e3 = self.k0b
            g0, g1, g2, g3 = self.k1b
            pa0, pa1, pa2, pa3, pb0, pb1, pb2, pb3 = p
            self.w = (
                -r0 * (a0 + c0 * pa0),
                -r1 * (a1 + c1 * pa1),
                -r2 * (a2 + c2 * pa2),
                -r3 * (a3 + c3 * pa3),
                r0 * (e0 + g0 * pb0),
                r1 * (e1 + g1 * pb1),
                r2 * (e2 + g2 * pb2),
                r3 * (e3 + g3 * pb3),
            )
            self.p = p
        q, v = self.q, self.v
        q0, q1, q2, q3 = q
        v0, v1, v2, v3 = v
        a1 = self._acceleration(self.qa, q, v, self.jac, self.fu)  # the first stage's hand is begin's
        mid, end = self._user_at(0.5), self._user_at(1.0)
        half = 0.5 * dt
        b0, b1, b2, b3 = a1
        s2 = [q0 + half * v0, q1 + half * v1, q2 + half * v2, q3 + half * v3]
        w2 = [v0 + half * b0, v1 + half * b1, v2 + half * b2, v3 + half * b3]
        a2 = self._stage(s2, w2, mid)
        c0, c1, c2, c3 = a2
        u0, u1, u2, u3 = w2
        s3 = [q0 + half * u0, q1 + half * u1, q2 + half * u2, q3 + half * u3]
        w3 = [v0 + half * c0, v1 + half * c1, v2 + half * c2, v3 + half * c3]
        a3 = self._stage(s3, w3, mid)
        d0, d1, d2, d3 = a3
        y0, y1, y2, y3 = w3
        s4 = [q0 + dt * y0, q1 + dt * y1, q2 + dt * y2, q3 + dt * y3]
        w4 = [v0 + dt * d0, v1 + dt * d1, v2 + dt * d2, v3 + dt * d3]
        e0, e1, e2, e3 = self._stage(s4, w4, end)
        z0, z1, z2, z3 = w4
        sixth = dt / 6.0
        q_next = [
            q0 + sixth * (v0 + 2.0 * u0 + 2.0 * y0 + z0),
            q1 + sixth * (v1 + 2.0 * u1 + 2.0 * y1 + z1),
            q2 + sixth * (v2 + 2.0 * u2 + 2.0 * y2 + z2),
            q3 + sixth * (v3 + 2.0 * u3 + 2.0 * y3 + z3),
        ]
        v_next = [
            v0 + sixth * (b0 + 2.0 * c0 + 2.0 * d0 + e0),
            v1 + sixth * (b1 + 2.0 * c1 + 2.0 * d1 + e1),
            v2 + sixth * (b2 + 2.0 * c2 + 2.0 * d2 + e2),
            v3 + sixth * (b3 + 2.0 * c3 + 2.0 * d3 + e3),
        ]
        return q_next, v_next


def valve_stepper(valves: Valves, dt: float) -> Callable[[Floats, Floats], Floats]:
    """:meth:`Valves.step` by dt [s] on lists of floats (pressures, command [kPa] -> pressures
    [kPa]): the same lag, rate cap and supply range, element by element."""
    lag = -math.expm1(-dt / valves.time_constant)
    cap = valves.max_rate * dt
    low, high = valves.p_min, valves.p_max

    def step(p: Floats, command: Floats) -> Floats:
        out = []
        for pj, cj in zip(p, command, strict=True):
            change = (cj - pj) * lag
            if change < -cap:
                change = -cap
            elif change > cap:
                change = cap
            pj = pj + change
            if pj < low:
                pj = low
            elif pj > high:
                pj = high
            out.append(pj)
        return out

    return step
