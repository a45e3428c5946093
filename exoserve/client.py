"""Python client of the exoserve v1 HTTP contract (httpx) and its WebSocket stream (websockets).

>>> from exoserve.client import Client, band
>>> with Client("http://127.0.0.1:8000") as c:                      # doctest: +SKIP
...     answer = c.plan([0.7, 0.26, 0.78, 0.17], band([0.35, -0.25, -0.75], 100.0))
...     answer.status, answer.pressure_a

Answers are the pydantic models of :mod:`exoserve.api.schemas`; a 4xx answer raises
:class:`ServiceError` carrying the service's ``detail``. Units: SI, pressures in kPa, angles in
radians; Cartesian quantities in the ``frame`` asked for (``robot`` or ``unity``).
"""

from __future__ import annotations

import contextlib
import json
import typing
from collections.abc import Callable, Sequence
from typing import Any, Self, TypeVar

import httpx
from pydantic import BaseModel

from exoserve.api import schemas

Vector = Sequence[float]
_M = TypeVar("_M", bound=BaseModel)


def _floats(values) -> list:
    """Any array-like (lists, tuples, NumPy arrays of any dtype, nested) as plain floats;
    a value that is not a number is sent as it is (the service says what is wrong)."""
    items = values.tolist() if hasattr(values, "tolist") else list(values)
    out = []
    for v in items:
        nested = isinstance(v, list | tuple) or int(getattr(v, "ndim", 0)) > 0  # a row of a matrix
        out.append(_floats(v) if nested else _number(v))
    return out


def _number(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return v


class ServiceError(Exception):
    """The service answered with an error status; ``detail`` says what to fix."""

    def __init__(self, status_code: int, detail: str, errors: list | None = None) -> None:
        self.status_code, self.detail, self.errors = status_code, detail, errors
        super().__init__(f"{status_code}: {detail}")


def direction(vector: Vector, stiffness: float, along: str = "force") -> dict:
    """Target: ``stiffness`` [N/m] along ``vector``; ``along``: ``force`` (a push along it,
    the default) or ``motion`` (the hand moved along it)."""
    return {"kind": "direction", "direction": _floats(vector), "stiffness": stiffness, "along": along}


def band(anchor: Vector, stiffness: float, rest_length: float | None = None, along: str = "force") -> dict:
    """Target: a rubber band of ``stiffness`` [N/m] from the hand to ``anchor`` [m]; with
    ``rest_length`` [m] the band also pulls (that force enters the torque command)."""
    out: dict = {"kind": "band", "anchor": _floats(anchor), "stiffness": stiffness, "along": along}
    if rest_length is not None:
        out["rest_length"] = rest_length
    return out


def matrix(stiffness: Sequence[Vector]) -> dict:
    """Target: a full 3x3 Cartesian stiffness [N/m]."""
    return {"kind": "matrix", "stiffness": [_floats(r) for r in stiffness]}


def min_stiffness(directions: Sequence[Vector], stiffness: Sequence[float]) -> dict:
    """Target: at least ``stiffness[j]`` [N/m] along each ``directions[j]``, least pressure."""
    return {
        "kind": "min_stiffness",
        "directions": [_floats(d) for d in directions],
        "stiffness": _floats(stiffness),
    }


def plan_body(
    q: Vector,
    target: dict,
    hand_force: Vector | None,
    arm: str,
    frame: str,
    objective: str,
    previous: dict | None,
    stiffness_model: str = "full",
    pressure_weight: float | None = None,
    deadline_ms: float | None = None,
    wearer: str | dict | None = None,
) -> dict:
    """The JSON body of a plan request (also one stream message); unset options left out.
    ``deadline_ms``: the plan's wall-clock limit [ms] (default the service's
    ``plan_deadline_ms``, at most its ``max_deadline_ms``; a plan stopped at it has status
    ``timed_out``). ``wearer``: a profile name of the service's parameter file or a dict of
    wearer fields (see /v1/model wearer)."""
    body = {
        "arm": arm,
        "frame": frame,
        "q": _floats(q),
        "target": target,
        "objective": objective,
        "hand_force": None if hand_force is None else _floats(hand_force),
        "previous": previous,
        "stiffness_model": stiffness_model,
        "pressure_weight": pressure_weight,
        "deadline_ms": deadline_ms,
        "wearer": wearer,
    }
    return {k: v for k, v in body.items() if v is not None}


def render_frame(
    qd: Vector | None = None,
    hand_velocity: Vector | None = None,
    hand_acceleration: Vector | None = None,
    intent_t: float | None = None,
    injected_energy: float | None = None,
    posture: Vector | None = None,
    restart: bool = False,
) -> dict:
    """A stream message's ``render`` part (plan it in the arm's rendering session; the message
    needs ``t``): joint velocities ``qd`` [rad/s]; the intended hand velocity [m/s] and
    acceleration [m/s^2] at ``intent_t`` [s] (default the message's t), in the message's frame;
    ``injected_energy`` [J], the energy put into the user beyond the ideal band's, where
    measured; ``posture`` [rad], the redundant joint's reference, read when the session opens;
    ``restart``: open it anew. Unset options left out."""
    body: dict[str, Any] = {
        "qd": None if qd is None else _floats(qd),
        "hand_velocity": None if hand_velocity is None else _floats(hand_velocity),
        "hand_acceleration": None if hand_acceleration is None else _floats(hand_acceleration),
        "intent_t": None if intent_t is None else float(intent_t),
        "injected_energy": None if injected_energy is None else float(injected_energy),
        "posture": None if posture is None else _floats(posture),
        "restart": True if restart else None,
    }
    return {k: v for k, v in body.items() if v is not None}


def _pressures(answer: Any) -> dict:
    """``previous`` from a plan answer (a model or a compact dict) [kPa]."""
    if not isinstance(answer, dict):
        answer = answer.model_dump()
    return {"pressure_a": list(answer["pressure_a"]), "pressure_b": list(answer["pressure_b"])}


class _Closing:
    """Context-manager plumbing: ``with X(...) as x:`` closes x at the end."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        raise NotImplementedError


class Client(_Closing):
    """A synchronous client; use it as a context manager (one connection pool).

    Args:
        base_url: e.g. ``http://127.0.0.1:8000``.
        api_key: sent as ``X-API-Key`` when the service needs one.
        timeout: seconds for each request.
        frame: default frame of every call (``robot`` or ``unity``).
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        api_key: str | None = None,
        timeout: float = 10.0,
        frame: str = "robot",
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self.api_key = api_key
        self.frame = frame
        headers = {"X-API-Key": api_key} if api_key else {}
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    @typing.overload
    def _call(self, method: str, path: str, body: dict | None, model: type[_M]) -> _M: ...
    @typing.overload
    def _call(self, method: str, path: str, body: dict | None, model: None) -> dict: ...
    def _call(self, method: str, path: str, body: dict | None, model: type[_M] | None) -> _M | dict:
        # json.dumps writes NaN/Infinity as tokens: the service answers 422 with a detail,
        # as it does for every other bad value (httpx's own encoder would refuse them here).
        content = None if body is None else json.dumps(body)
        headers = None if body is None else {"Content-Type": "application/json"}
        try:
            r = self._http.request(method, path, content=content, headers=headers)
        except httpx.TransportError as exc:  # no answer at all: status 0
            raise ServiceError(0, f"no answer from {self.base_url}: {exc}") from exc
        if r.status_code >= 400:
            try:
                data = r.json()
            except ValueError:
                data = {"detail": r.text}
            raise ServiceError(r.status_code, str(data.get("detail")), data.get("errors"))
        return r.json() if model is None else model.model_validate(r.json())

    # -- endpoints --------------------------------------------------------------------------------
    def health(self) -> schemas.Health:
        return self._call("GET", "/v1/health", None, schemas.Health)

    def model(self) -> schemas.ModelInfo:
        return self._call("GET", "/v1/model", None, schemas.ModelInfo)

    def kinematics(
        self, q: Vector, arm: str = "right", frame: str | None = None, wearer: str | dict | None = None
    ) -> schemas.KinematicsResponse:
        body: dict = {"arm": arm, "frame": frame or self.frame, "q": _floats(q)}
        if wearer is not None:  # a profile name or a dict of wearer fields (/v1/model wearer)
            body["wearer"] = wearer
        return self._call("POST", "/v1/kinematics", body, schemas.KinematicsResponse)

    def stiffness(
        self,
        q: Vector,
        pressure_a: Vector,
        pressure_b: Vector,
        arm: str = "right",
        frame: str | None = None,
        hand_force: Vector | None = None,
        stiffness_model: str = "full",
        wearer: str | dict | None = None,
    ) -> schemas.StiffnessResponse:
        """The forward model at pressures [kPa]; ``hand_force`` [N] for the load term;
        ``wearer``: a profile name or a dict of wearer fields (/v1/model wearer)."""
        body: dict = {
            "arm": arm,
            "frame": frame or self.frame,
            "q": _floats(q),
            "pressure_a": _floats(pressure_a),
            "pressure_b": _floats(pressure_b),
            "stiffness_model": stiffness_model,
        }
        if hand_force is not None:
            body["hand_force"] = _floats(hand_force)
        if wearer is not None:
            body["wearer"] = wearer
        return self._call("POST", "/v1/stiffness", body, schemas.StiffnessResponse)

    def plan(
        self,
        q: Vector,
        target: dict,
        hand_force: Vector | None = None,
        arm: str = "right",
        frame: str | None = None,
        objective: str = "min_pressure",
        previous: dict | None = None,
        stiffness_model: str = "full",
        pressure_weight: float | None = None,
        deadline_ms: float | None = None,
        wearer: str | dict | None = None,
    ) -> schemas.PlanResponse:
        body = plan_body(
            q,
            target,
            hand_force,
            arm=arm,
            frame=frame or self.frame,
            objective=objective,
            previous=previous,
            stiffness_model=stiffness_model,
            pressure_weight=pressure_weight,
            deadline_ms=deadline_ms,
            wearer=wearer,
        )
        return self._call("POST", "/v1/plan", body, schemas.PlanResponse)

    def max_deadline_ms(self) -> float | None:
        """The longest ``deadline_ms`` the service allows [ms] (``/v1/model`` limits, asked
        once); None from a service that does not say."""
        if not hasattr(self, "_max_deadline_ms"):
            info = self._call("GET", "/v1/model", None, None)
            value = info.get("limits", {}).get("max_deadline_ms")
            self._max_deadline_ms: float | None = None if value is None else float(value)
        return self._max_deadline_ms

    def plan_trajectory(
        self,
        points: Sequence[dict],
        arm: str = "right",
        frame: str | None = None,
        objective: str = "min_pressure",
        stiffness_model: str = "full",
        pressure_weight: float | None = None,
        deadline_ms: float | str | None = "max",
        resume: bool = True,
        wearer: str | dict | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> schemas.TrajectoryResponse:
        """``points``: dicts with ``q``, ``target`` and optionally ``hand_force`` (and ``t``).

        ``deadline_ms``: each point's wall-clock limit [ms]; ``"max"`` (the default) asks for
        the service's ``max_deadline_ms``: a trajectory planned for later then gets the same
        answers on an idle and on a loaded machine; None: the service's ``plan_deadline_ms``
        (a frame's). ``resume``: a request stopped at the service's time limit (``truncated``)
        is sent again from its ``resume_from`` (with ``smooth``, from the last answer's
        pressures) until every point is planned; False returns the truncated answer.
        ``progress(done, total)``: called after each answer with the points planned so far and
        the points asked for (once for a trajectory planned in one request)."""
        if deadline_ms == "max":
            deadline_ms = self.max_deadline_ms()
        elif isinstance(deadline_ms, str):
            raise ValueError(f"deadline_ms is a number of ms, None or 'max', got {deadline_ms!r}")
        body: dict = {
            "arm": arm,
            "frame": frame or self.frame,
            "objective": objective,
            "stiffness_model": stiffness_model,
            "points": list(points),
        }
        if pressure_weight is not None:
            body["pressure_weight"] = pressure_weight
        if deadline_ms is not None:
            body["deadline_ms"] = deadline_ms
        if wearer is not None:  # a profile name or a dict of wearer fields (/v1/model wearer)
            body["wearer"] = wearer
        answer = self._call("POST", "/v1/plan/trajectory", body, schemas.TrajectoryResponse)
        planned = list(answer.points)
        total = len(body["points"])
        if progress is not None:
            progress(len(planned), total)
        while resume and answer.truncated and answer.resume_from:
            body["points"] = body["points"][answer.resume_from :]
            last = planned[-1]
            if objective == "smooth":
                body["previous"] = _pressures(last)
            answer = self._call("POST", "/v1/plan/trajectory", body, schemas.TrajectoryResponse)
            planned.extend(answer.points)
            if progress is not None:
                progress(len(planned), total)
        if resume and answer.truncated:  # not one point planned within the time limit
            raise ServiceError(503, answer.message or "the trajectory was stopped at its time limit")
        return answer.model_copy(update={"points": planned})

    def stream(self, timeout: float = 10.0) -> PlanStream:
        """A WebSocket stream of plan requests (use as a context manager)."""
        return PlanStream(self.base_url, self.api_key, timeout, self.frame)


class PlanStream(_Closing):
    """``/v1/plan/stream``: one plan per message; errors come back as :class:`ServiceError`
    and leave the connection open."""

    def __init__(self, base_url: str, api_key: str | None, timeout: float, frame: str) -> None:
        from websockets.sync.client import connect

        url = base_url.replace("http://", "ws://").replace("https://", "wss://") + "/v1/plan/stream"
        headers = {"X-API-Key": api_key} if api_key else None
        self._stack = contextlib.ExitStack()
        self._ws = self._stack.enter_context(
            connect(
                url,
                additional_headers=headers,
                open_timeout=timeout,
                close_timeout=timeout,
                max_size=2**22,
            )
        )
        self._timeout = timeout
        self.frame = frame
        self._next_id = 0

    def close(self) -> None:
        self._stack.close()

    def send_raw(self, text: str) -> dict[str, Any]:
        """Send one message as is and return the decoded answer (for tests and tools)."""
        self._ws.send(text)
        return json.loads(self._ws.recv(timeout=self._timeout))

    def plan(
        self,
        q: Vector,
        target: dict,
        hand_force: Vector | None = None,
        arm: str = "right",
        frame: str | None = None,
        objective: str = "min_pressure",
        stiffness_model: str = "full",
        deadline_ms: float | None = None,
        t: float | None = None,
        render: dict | None = None,
    ) -> schemas.StreamAnswer:
        """One plan; ``t`` [s]: the client's clock when the pressures apply (the valves' reach
        from the last message with t); ``render``: plan in the arm's rendering session
        (:func:`render_frame`; needs ``t``): the answer's pressures are then the valves' command
        and its ``render`` the plan it leads to."""
        self._next_id += 1
        frame = frame or self.frame
        msg = plan_body(
            q,
            target,
            hand_force,
            arm=arm,
            frame=frame,
            objective=objective,
            previous=None,
            stiffness_model=stiffness_model,
            pressure_weight=None,
            deadline_ms=deadline_ms,
        )
        msg["id"] = self._next_id
        if t is not None:
            msg["t"] = float(t)
        if render is not None:
            msg["render"] = render
        answer = self.send_raw(json.dumps(msg))
        if "error" in answer:
            err = answer["error"]
            raise ServiceError(answer.get("status_code", 422), err.get("detail"), err.get("errors"))
        return schemas.StreamAnswer.model_validate(answer)
