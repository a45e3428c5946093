"""Random VALID plan requests, as the v1 contract defines them, and what every answer must be.

Used by tests/test_valid_input_fuzz.py. A body is drawn from its own generator,
``numpy.random.default_rng((SEED, kind, index))``, so ``make_body(space, kind, index)`` gives it
back alone: a failure is reproduced from its kind and index (or from the JSON it prints).

Valid means what a client reads from /v1/model and the schema (exoserve/api/schemas.py): q
within each joint's actuation range (its ends and exact zeros included), both arms and frames,
every target kind (direction and band along force or motion, band with and without
rest_length, a symmetric positive-definite matrix whose eigenvalues lie within the target
stiffness range, min_stiffness with 1-6 directions), both objectives and stiffness models,
hand_force within max_hand_force or absent, previous within the supply range or absent,
pressure_weight within its range or absent. The edge cases real clients send are drawn often:
angles exactly at a bound or 0, directions with exact zeros and tiny or denormal components
(-6.6e-175, 5e-324), axis directions, near-singular matrices, numbers rounded to 6 decimals
(as a client's JSON writer does), anchors close to the hand, forces at the limit.

An answer to such a request is a plan (checked by :func:`check_plan`) or an
:class:`~exoserve.errors.InputError` with a message (the HTTP 422 of a request that is valid
JSON but out of a physical range: a stretched elbow, a band pulling harder than the force
limit). Anything else would be an HTTP 500.
"""

from __future__ import annotations

import json
import math
import traceback
from dataclasses import dataclass

import numpy as np
import orjson

from exoserve.api.schemas import PlanRequest, PlanResponse, TrajectoryRequest
from exoserve.api.service import Service
from exoserve.errors import InputError
from exoserve.model.frames import matrix_from_robot, matrix_to_robot, vector_from_robot, vector_to_robot
from exoserve.planning import plans
from exoserve.stiffness.compliance import unit_direction

SEED = 20_021  # issue 21
KINDS = ("direction", "band", "matrix", "min_stiffness", "motion", "smooth")
TINY = (6.6e-175, 5e-324, 1e-310, 2.2250738585072014e-308, 1e-300, 1e-30, 1e-12)

# Tolerances of the checks of an "ok" answer, recomputed by the forward model at the answer's
# pressures (/v1/stiffness's computation). STATUS_MEANINGS promises 1e-9 (direction, band) and
# 1e-6 (matrix); the forward model is evaluated independently, hence the margins.
ALONG_RTOL = 1e-7
MATRIX_RTOL = 2e-6
TORQUE_ATOL = 1e-6  # N m, relative to 1 + |torque command|


@dataclass
class Space:
    """What a client knows of the service: /v1/model (ranges, limits) and the hand position
    (/v1/kinematics) for band anchors."""

    svc: Service

    def __post_init__(self) -> None:
        info = self.svc.model_info
        self.ranges = {
            a["name"]: np.array([j["actuation_range"] for j in a["joints"]], float) for a in info["arms"]
        }
        self.p_min = float(info["actuator"]["pressure_min"])
        self.p_max = float(info["actuator"]["pressure_max"])
        lim = info["limits"]
        self.max_force = float(lim["max_hand_force"])
        self.k_min = float(lim["min_target_stiffness"])
        self.k_max = float(lim["max_target_stiffness"])
        # documented in the parameter file ([limits] max_pressure_weight), not in /v1/model
        self.max_rho = float(self.svc.exo.config.limits.max_pressure_weight)
        self.margin = float(info["planning"]["stability_margin"])
        # a request's own plan deadline [ms], at most the service's (where the contract has one)
        has = "deadline_ms" in PlanRequest.model_fields and "plan_deadline_ms" in lim
        self.deadline_ms = float(lim["plan_deadline_ms"]) if has else None

    def hand(self, arm: str, q: list[float], frame: str) -> np.ndarray:
        pos = self.svc.exo.arm(arm).kinematics(np.array(q)).position
        return vector_from_robot(np.asarray(pos, float), frame)


# -- drawing -------------------------------------------------------------------------------------
def _pick(rng, seq):
    """One of ``seq`` (numpy's Generator.choice costs ~20 us a call; this ~0.3)."""
    return seq[int(rng.random() * len(seq))]


def _sign(rng) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def _r6(x: float) -> float:
    return float(round(x, 6))


def _maybe_round(rng, values: list[float]) -> list[float]:
    """As a client's JSON writer does, a third of the time: 6 decimals."""
    return [_r6(v) for v in values] if rng.random() < 0.33 else values


def draw_q(rng, space: Space, arm: str) -> list[float]:
    lohi = space.ranges[arm]
    u = rng.random()
    if u < 0.03:
        q = [min(max(0.0, lo), hi) for lo, hi in lohi]  # all zero (or the nearest end)
    else:
        q = []
        for lo, hi in lohi:
            v = rng.random()
            if v < 0.07:
                x = lo
            elif v < 0.14:
                x = hi
            elif v < 0.20 and lo <= 0.0 <= hi:
                x = 0.0
            elif v < 0.24:  # just inside an end
                tiny = _pick(rng, TINY)
                x = lo + tiny if rng.random() < 0.5 else hi - tiny
            else:
                x = float(rng.uniform(lo, hi))
                if rng.random() < 0.4:
                    x = min(max(_r6(x), lo), hi)
            q.append(float(x))
        if u < 0.08:
            q[2] = 0.0  # the stretched elbow (several failures were here)
    return q


def draw_vector(rng) -> list[float]:
    """A direction as clients write one: random, axis-aligned, with exact zeros, tiny or
    denormal components, at any scale; never all zero."""
    while True:
        u = rng.random()
        if u < 0.2:  # an axis, perhaps with a tiny crumb from a rotation
            v = [0.0, 0.0, 0.0]
            v[_pick(rng, (0, 1, 2))] = _sign(rng)
            for i in range(3):
                if v[i] == 0.0 and rng.random() < 0.5:
                    v[i] = _sign(rng) * _pick(rng, TINY)
        else:
            v = []
            for _ in range(3):
                w = rng.random()
                if w < 0.15:
                    v.append(0.0)
                elif w < 0.30:
                    v.append(_sign(rng) * _pick(rng, TINY))
                else:
                    v.append(float(rng.normal()))
            v = _maybe_round(rng, v)
        w = rng.random()
        if w < 0.1:  # any non-zero length
            scale = 10.0 ** float(rng.uniform(-30, 30))
            v = [x * scale for x in v]
        elif w < 0.12:
            scale = _pick(rng, (1e-300, 1e300, 1e-200, 1e200))
            v = [x * scale for x in v]
        if any(x != 0.0 for x in v) and all(math.isfinite(x) for x in v):
            return v


def draw_stiffness(rng, space: Space) -> float:
    u = rng.random()
    if u < 0.65:  # what a haptic scene asks for
        return _r6(10.0 ** float(rng.uniform(0.0, 4.0)))
    if u < 0.85:
        return float(10.0 ** rng.uniform(math.log10(space.k_min), math.log10(space.k_max)))
    if u < 0.92:
        return _pick(rng, (space.k_min, space.k_max))
    return _pick(rng, (1.0, 10.0, 50.0, 100.0, 200.0, 500.0, 1000.0))


def draw_force(rng, space: Space) -> list[float]:
    f = []
    for _ in range(3):
        u = rng.random()
        if u < 0.7:  # what a haptic scene renders
            f.append(float(rng.normal(0.0, 15.0)))
        elif u < 0.78:
            f.append(0.0)
        elif u < 0.83:
            f.append(_sign(rng) * space.max_force)  # at the limit
        elif u < 0.88:
            f.append(float(rng.uniform(-space.max_force, space.max_force)))
        elif u < 0.95:
            f.append(_sign(rng) * _pick(rng, TINY))
        else:
            f.append(float(rng.normal(0.0, 100.0)))
    f = [min(max(x, -space.max_force), space.max_force) for x in f]
    return _maybe_round(rng, f)


def draw_pressures(rng, space: Space) -> list[float]:
    out = []
    for _ in range(4):
        u = rng.random()
        if u < 0.1:
            out.append(space.p_min)
        elif u < 0.2:
            out.append(space.p_max)
        else:
            out.append(float(rng.uniform(space.p_min, space.p_max)))
    return _maybe_round(rng, out)


def _rotation(rng) -> np.ndarray:
    if rng.random() < 0.2:  # axis-aligned: exact zeros off the diagonal
        return np.eye(3)[rng.permutation(3)]
    qm, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return qm * np.sign(np.diag(r))


def _reachable(rng, space: Space, arm: str, q: list[float], frame: str) -> np.ndarray:
    """The Cartesian stiffness of joint stiffnesses within their intervals at q (joints model,
    gravity only): a target the planner can meet, as a scene that read /v1/stiffness sends."""
    a = space.svc.exo.arm(arm)
    kin = a.kinematics(np.array(q))
    ivs = a.joints.intervals(q, kin.gravity)
    kq = np.array([float(rng.uniform(iv.kq_min, iv.kq_max)) if iv.feasible else 1.0 for iv in ivs])
    bc = (kin.jacobian / kq) @ kin.jacobian.T
    return matrix_from_robot(np.linalg.inv(bc), frame)


def draw_matrix(rng, space: Space, arm: str, q: list[float], frame: str) -> list[list[float]]:
    """A symmetric positive-definite 3x3 whose eigenvalues lie within the target range."""
    lo, hi = space.k_min, space.k_max
    tries = 0
    while True:
        tries += 1
        u = rng.random()
        if u < 0.25 and tries < 4:
            with np.errstate(all="ignore"):
                try:
                    m = _reachable(rng, space, arm, q, frame)
                except np.linalg.LinAlgError:
                    continue
            if not np.all(np.isfinite(m)):
                continue
        elif u < 0.45:  # as a client builds one: A A^T + a little, written with 6 decimals
            a = rng.normal(0.0, float(10.0 ** rng.uniform(-0.5, 2.0)), size=(3, 3))
            m = a @ a.T + np.eye(3) * float(10.0 ** rng.uniform(-1.0, 1.0))
        else:
            if u < 0.7:  # a haptic scene's range
                lam = 10.0 ** rng.uniform(0.0, 4.0, size=3)
            elif u < 0.8:  # anything in range
                lam = 10.0 ** rng.uniform(math.log10(lo), math.log10(hi), size=3)
            elif u < 0.9:  # near-singular: one soft axis, or one stiff one
                lam = 10.0 ** rng.uniform(1.0, 4.0, size=3)
                lam[0] = lo * float(10.0 ** rng.uniform(0.0, 1.0))
                if rng.random() < 0.5:
                    lam[1] = hi * float(10.0 ** rng.uniform(-1.0, 0.0))
            elif u < 0.95:  # a multiple of the identity, or two equal eigenvalues
                lam = np.full(3, float(10.0 ** rng.uniform(0.0, 4.0)))
                if rng.random() < 0.5:
                    lam[2] = float(10.0 ** rng.uniform(0.0, 4.0))
            else:  # at the ends of the range
                lam = np.array([_pick(rng, (lo, hi, 100.0)) for _ in range(3)])
            r = _rotation(rng)
            m = (r * lam) @ r.T
        m = 0.5 * (m + m.T)
        rows = [[float(m[i, j]) for j in range(3)] for i in range(3)]
        if rng.random() < 0.5:
            rows = [[_r6(x) for x in row] for row in rows]
        for i in range(3):  # exactly symmetric, as JSON carries it
            for j in range(i):
                rows[i][j] = rows[j][i]
        ev = np.linalg.eigvalsh(np.array(rows))
        if ev[0] >= lo and ev[-1] <= hi and ev[-1] <= 1e12 * ev[0]:
            return rows


def draw_anchor(rng, space: Space, arm: str, q: list[float], frame: str) -> list[float]:
    hand = space.hand(arm, q, frame)
    u = rng.random()
    if u < 0.15:  # close to the hand, not at it
        length = float(10.0 ** rng.uniform(-9.0, -4.0))
    elif u < 0.9:
        length = float(10.0 ** rng.uniform(-3.0, 0.3))
    else:
        length = float(rng.uniform(0.5, 3.0))
    d = rng.normal(size=3)
    if rng.random() < 0.25:  # straight along an axis
        d = np.zeros(3)
        d[_pick(rng, (0, 1, 2))] = _sign(rng)
    anchor = hand + length * d / np.linalg.norm(d)
    out = [float(x) for x in anchor]
    if length > 1e-3 and rng.random() < 0.33:
        out = [_r6(x) for x in out]
    return out


def draw_target(rng, space: Space, kind: str, arm: str, q: list[float], frame: str) -> dict:
    if kind == "smooth":
        return draw_target(rng, space, "direction" if rng.random() < 0.5 else "band", arm, q, frame)
    if kind == "motion":
        kind = "direction" if rng.random() < 0.5 else "band"
        t = draw_target(rng, space, kind, arm, q, frame)
        t["along"] = "motion"
        return t
    if kind == "direction":
        t = {"kind": "direction", "direction": draw_vector(rng), "stiffness": draw_stiffness(rng, space)}
        if rng.random() < 0.2:
            t["along"] = "force"
        return t
    if kind == "band":
        t = {
            "kind": "band",
            "anchor": draw_anchor(rng, space, arm, q, frame),
            "stiffness": draw_stiffness(rng, space),
        }
        u = rng.random()
        if u < 0.5:
            length = float(np.linalg.norm(np.array(t["anchor"]) - space.hand(arm, q, frame)))
            v = rng.random()
            if v < 0.15:
                t["rest_length"] = 0.0
            elif v < 0.3:
                t["rest_length"] = length
            else:
                t["rest_length"] = float(rng.uniform(0.0, 1.2 * length))
            if rng.random() < 0.5:  # a pull within the force limit, mostly
                t["stiffness"] = _r6(10.0 ** float(rng.uniform(0.0, 3.0)))
        if rng.random() < 0.2:
            t["along"] = "force"
        return t
    if kind == "matrix":
        return {"kind": "matrix", "stiffness": draw_matrix(rng, space, arm, q, frame)}
    if kind == "min_stiffness":
        n = _pick(rng, (1, 2, 3, 4, 5, 6))
        return {
            "kind": "min_stiffness",
            "directions": [draw_vector(rng) for _ in range(n)],
            "stiffness": [draw_stiffness(rng, space) for _ in range(n)],
        }
    raise ValueError(kind)


def make_body(space: Space, kind: str, index: int) -> dict:
    """The ``index``-th valid request body of ``kind`` (one of :data:`KINDS`)."""
    rng = np.random.default_rng((SEED, KINDS.index(kind), index))
    arm = "right" if rng.random() < 0.5 else "left"
    frame = "robot" if rng.random() < 0.6 else "unity"
    q = draw_q(rng, space, arm)
    body: dict = {"q": q, "target": draw_target(rng, space, kind, arm, q, frame)}
    if arm == "left" or rng.random() < 0.3:
        body["arm"] = arm
    if frame == "unity" or rng.random() < 0.3:
        body["frame"] = frame
    smooth = rng.random() < 0.5 or kind == "smooth"
    if kind == "motion" and rng.random() < 0.95:
        smooth = False  # motion is planned min_pressure only (smooth: a clear 422)
    if smooth or rng.random() < 0.3:
        body["objective"] = "smooth" if smooth else "min_pressure"
    model = "full" if rng.random() < 0.5 else "joints"
    if model == "joints" or rng.random() < 0.3:
        body["stiffness_model"] = model
    if rng.random() < 0.5:
        body["hand_force"] = draw_force(rng, space)
    # smooth from a previous point is the slow case of direction and band (tens of ms; the
    # kind "smooth" draws it always): drawn less often there
    with_previous = rng.random() < 0.5
    if smooth and kind in ("direction", "band") and rng.random() < 0.92:
        with_previous = False
    if with_previous or kind == "smooth":
        prev: dict = {"pressure_a": draw_pressures(rng, space)}
        if rng.random() < 0.75:
            prev["pressure_b"] = draw_pressures(rng, space)
        body["previous"] = prev
    u = rng.random()
    if u < 0.08:
        body["pressure_weight"] = 0.0
    elif u < 0.12:
        body["pressure_weight"] = space.max_rho
    elif u < 0.3:
        body["pressure_weight"] = float(10.0 ** rng.uniform(-3.0, math.log10(space.max_rho)))
    if space.deadline_ms is not None and rng.random() < 0.1:  # drawn last: the rest stays put
        body["deadline_ms"] = _pick(rng, (1e-3, 0.1, 1.0, 5.0, space.deadline_ms))
    return body


# -- planning and checking -------------------------------------------------------------------------
class Failure(AssertionError):
    """A valid request answered otherwise than with a correct plan or a clear 4xx."""


def _finite_everywhere(answer: dict) -> None:
    """No NaN or Infinity in any number of the answer (orjson would write them as null)."""
    for k, v in answer.items():
        if v is None or isinstance(v, (str, bool)):
            continue
        if isinstance(v, float):
            bad = not math.isfinite(v)
        else:
            a = np.asarray(v)
            if a.dtype.kind not in "fiu":
                continue  # (infeasible_joints: names)
            bad = not bool(np.isfinite(a).all())
        if bad:
            shown = v.tolist() if isinstance(v, np.ndarray) else v
            raise Failure(f"answer.{k} has NaN or Infinity: {shown}")


def check_plan(space: Space, req: PlanRequest, answer: dict) -> None:
    """Everything a plan answer to a valid request must be (raises :class:`Failure`)."""
    status = answer["status"]
    if status not in plans.STATUSES:
        raise Failure(f"status {status!r} is not one of {plans.STATUSES}")
    _finite_everywhere(answer)  # orjson would write NaN as null: check before encoding
    try:
        PlanResponse.model_validate(orjson.loads(orjson.dumps(answer, option=orjson.OPT_SERIALIZE_NUMPY)))
    except Exception as exc:  # noqa: BLE001 - the contract, whatever the reason
        raise Failure(f"the answer breaks the PlanResponse schema: {exc}") from None
    pa, pb = np.asarray(answer["pressure_a"], float), np.asarray(answer["pressure_b"], float)
    for name, p in (("pressure_a", pa), ("pressure_b", pb)):
        if p.shape != (4,) or not np.all(np.isfinite(p)):
            raise Failure(f"{name} is not 4 finite numbers: {p.tolist()}")
        if np.any(p < space.p_min) or np.any(p > space.p_max):
            raise Failure(f"{name} {p.tolist()} is outside [{space.p_min:g}, {space.p_max:g}] kPa")
    if status not in ("rate_limited", "timed_out") and (status == "infeasible") != bool(
        answer["infeasible_joints"]
    ):
        # (rate_limited and timed_out name the joints whose torque their pressures leave
        # unbalanced: a cut plan stays timed_out whatever it met)
        raise Failure(f"status {status} with infeasible_joints {answer['infeasible_joints']}")
    if status != "ok" and not answer["message"]:
        raise Failure(f"status {status} without a message")
    if status == "rate_limited" and (
        "pressure limits" in answer["message"] or "valves" not in answer["message"]
    ):
        raise Failure(f"a rate_limited message that does not say the valves bind: {answer['message']}")
    unstable_said = (status == "rate_limited" and "not give a stable equilibrium" in answer["message"]) or (
        status == "timed_out" and "stable: false" in answer["message"]
    )
    if (
        status not in ("unstable", "infeasible")
        and not unstable_said
        and not (answer["stable"] and answer["min_eigenvalue"] > 0)
    ):
        raise Failure(f"status {status} but unstable (min eigenvalue {answer['min_eigenvalue']:.6g} N m/rad)")
    if not answer["infeasible_joints"] and status != "rate_limited":  # every joint holds its torque
        tq, tc = np.asarray(answer["joint_torque"]), np.asarray(answer["torque_command"])
        if np.any(np.abs(tq - tc) > TORQUE_ATOL * (1.0 + np.abs(tc))):
            raise Failure(f"status {status} but the torque {tq.tolist()} is not the command {tc.tolist()}")
    if status == "timed_out" and req.previous is not None:  # one frame of the valves from it
        _check_within_a_frame(space, answer, req.previous.pressure_a, req.previous.pressure_b, "previous")
    if status == "ok":
        _check_met(space, req, answer, pa, pb)


def _check_within_a_frame(space: Space, answer: dict, prev_a, prev_b, what: str) -> None:
    """A timed_out answer moves no bundle further from ``prev_a``/``prev_b`` [kPa] (b: None,
    unknown) than the valves go in one frame ([valves] max_rate / [controller] frame_rate)."""
    cfg = space.svc.exo.config
    reach = cfg.valves.max_rate / cfg.controller.frame_rate
    step = float(np.max(np.abs(np.subtract(answer["pressure_a"], prev_a))))
    if prev_b is not None:
        step = max(step, float(np.max(np.abs(np.subtract(answer["pressure_b"], prev_b)))))
    if step > reach + 1e-6:
        raise Failure(f"a timed_out answer {step:.6g} kPa from {what}: one frame of the valves is {reach:g}")


def _check_met(space: Space, req: PlanRequest, answer: dict, pa: np.ndarray, pb: np.ndarray) -> None:
    """An "ok" plan meets its target, by the forward model at its pressures (/v1/stiffness's
    computation, robot frame), with the device's force: hand_force plus the band's pull."""
    frame = req.frame
    force = None
    if answer.get("band_force") is not None:
        force = vector_to_robot(np.asarray(answer["band_force"], float), frame)
    if req.hand_force is not None:
        hf = vector_to_robot(np.asarray(req.hand_force, float), frame)
        force = hf if force is None else hf + force
    model = answer["stiffness_model"]
    st = space.svc.exo.arm(req.arm).stiffness(req.q, pa, pb, force, model)
    if not st.stable or st.cartesian_compliance is None:
        raise Failure(f"status ok but unstable (min eigenvalue {st.min_eigenvalue:.6g} N m/rad)")
    if model == "full" and st.min_eigenvalue < space.margin * (1.0 - 1e-6):
        raise Failure(
            f"status ok but the least eigenvalue of K, {st.min_eigenvalue:.6g} N m/rad, is under "
            f"the stability margin {space.margin:g} (planning.stability_margin)"
        )
    bc, kc = st.cartesian_compliance, st.cartesian_stiffness
    t = req.target
    if t.kind == "matrix":
        bt = np.linalg.inv(matrix_to_robot(np.asarray(t.stiffness, float), frame))
        err = float(np.linalg.norm(bc - bt) / np.linalg.norm(bt))
        if not err <= MATRIX_RTOL:
            raise Failure(f"status ok but the compliance error is {err:.3g} (> {MATRIX_RTOL:g})")
        return
    if t.kind == "min_stiffness":
        dirs = np.array([unit_direction(vector_to_robot(np.asarray(d, float), frame)) for d in t.directions])
        got = 1.0 / np.sum((dirs @ bc) * dirs, axis=1)
        if np.any(got < np.asarray(t.stiffness) * (1.0 - ALONG_RTOL)):
            raise Failure(f"status ok but the stiffness along the directions {got.tolist()} < {t.stiffness}")
        return
    if t.kind == "direction":
        c = unit_direction(vector_to_robot(np.asarray(t.direction, float), frame))
    else:  # the band's, hand -> anchor, as the answer gives it
        c = unit_direction(vector_to_robot(np.asarray(answer["direction"], float), frame))
    got = float(c @ kc @ c) if t.along == "motion" else 1.0 / float(c @ bc @ c)
    k = float(t.stiffness)
    if not abs(got - k) <= ALONG_RTOL * k:
        raise Failure(f"status ok but the stiffness along c is {got:.12g}, target {k:.12g} N/m")


def _unexpected(exc: Exception) -> Failure:
    tb = "".join(traceback.format_exception(exc, limit=-4))
    return Failure(f"{type(exc).__name__}: {exc}\n{tb}")


def plan_one(space: Space, body: dict) -> str:
    """Plan ``body`` in-process as the service does: the outcome ("plan <status>" or "refused
    <error class>"), or :class:`Failure` with the traceback of what would be a 500."""
    try:
        req = PlanRequest.model_validate(body)
    except Exception as exc:  # the generator must make only schema-valid bodies
        raise Failure(f"the generator made a body the schema refuses: {exc}") from None
    try:
        answer, _ = space.svc.plan(req)
    except InputError as exc:
        if not str(exc).strip():
            raise Failure(f"{type(exc).__name__} without a message") from None
        return f"refused {type(exc).__name__}"
    except Exception as exc:  # noqa: BLE001 - an HTTP 500
        raise _unexpected(exc) from None
    check_plan(space, req, answer)
    return f"plan {answer['status']}"


FRAME_S = 1 / 90  # s: the points' t in a timed trajectory, one frame apart


def trajectory_body(bodies: list[dict], objective: str, model: str, timed: bool = False) -> dict:
    """A trajectory request of the points of ``bodies`` (one arm and frame: the first's), its
    previous and pressure weight the first body's; ``timed``: the points one frame apart in
    ``t`` (each within the valves' reach from the one before)."""
    first = bodies[0]
    points = []
    for i, b in enumerate(bodies):
        pt = {"q": b["q"], "target": b["target"]}
        if "hand_force" in b:
            pt["hand_force"] = b["hand_force"]
        if timed:
            pt["t"] = i * FRAME_S
        points.append(pt)
    t: dict = {
        "arm": first.get("arm", "right"),
        "frame": first.get("frame", "robot"),
        "objective": objective,
        "stiffness_model": model,
        "points": points,
    }
    for key in ("previous", "pressure_weight"):
        if key in first:
            t[key] = first[key]
    return t


def plan_trajectory(space: Space, body: dict) -> str:
    """Plan a trajectory body in-process as POST /v1/plan/trajectory does (slice by slice) and
    check every point's answer as a single plan's; the outcome, or :class:`Failure`."""
    try:
        req = TrajectoryRequest.model_validate(body)
    except Exception as exc:
        raise Failure(f"the generator made a trajectory the schema refuses: {exc}") from None
    try:
        job = space.svc.trajectory_job(req)
        answers: list[dict] = []
        while job.done < len(job.points):
            answers += job.plan_next()
    except InputError as exc:
        if not str(exc).strip():
            raise Failure(f"{type(exc).__name__} without a message") from None
        return f"refused {type(exc).__name__}"
    except Exception as exc:  # noqa: BLE001 - an HTTP 500
        raise _unexpected(exc) from None
    if len(answers) != len(req.points):
        raise Failure(f"{len(answers)} answers to {len(req.points)} points")
    shared = {"arm": req.arm, "frame": req.frame, "stiffness_model": req.stiffness_model}
    reach = space.svc.exo.config.valves.max_rate * FRAME_S
    for i, (pt, answer) in enumerate(zip(body["points"], answers, strict=True)):
        try:
            check_plan(
                space, PlanRequest.model_validate({k: v for k, v in pt.items() if k != "t"} | shared), answer
            )
        except Failure as exc:
            raise Failure(f"point {i}: {exc}") from None
        if i and "t" in pt:  # within the valves' reach from the point before
            before = answers[i - 1]
            step = max(
                float(np.max(np.abs(np.subtract(answer[k], before[k])))) for k in ("pressure_a", "pressure_b")
            )
            if step > reach + 1e-6:
                raise Failure(f"point {i}: {step:.6g} kPa of change in one frame, the valves make {reach:g}")
        elif answer["status"] == "rate_limited":
            raise Failure(f"point {i}: rate_limited without t")
        elif answer["status"] == "timed_out":  # within one frame of the point before
            if i:
                before = answers[i - 1]
                prev_a, prev_b = before["pressure_a"], before["pressure_b"]
            elif req.previous is not None:
                prev_a, prev_b = req.previous.pressure_a, req.previous.pressure_b
            else:
                continue
            try:
                _check_within_a_frame(space, answer, prev_a, prev_b, "the point before")
            except Failure as exc:
                raise Failure(f"point {i}: {exc}") from None
    return f"trajectory of {len(answers)}"


def reproducer(kind: str, index: int, body: dict, what: str) -> str:
    return f"{kind} #{index} (seed {SEED}): {what}\nrequest body:\n{json.dumps(body)}"
