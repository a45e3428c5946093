"""Sync and async clients of the exoserve v1 HTTP API, and streams that reconnect.

Vectors may be any array-like (lists, tuples, NumPy arrays of any dtype): they are sent as
JSON numbers. Every failure raises an :class:`~exoserve_client.errors.ExoserveError` subclass.
The HTTP transport and the timeouts can be injected (``transport=httpx.MockTransport(...)``,
``timeout=httpx.Timeout(...)``).
"""

from __future__ import annotations

import asyncio
import json
import math
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Self, TypeVar

import httpx
from pydantic import BaseModel

from exoserve_client import errors, models
from exoserve_client.slew import Slew
from exoserve_client.targets import Target, number, vector

_M = TypeVar("_M", bound=BaseModel)
# progress(done, total): points planned so far and points asked for, after each answer
Progress = Callable[[int, int], None]
STREAM_PATH = "/v1/plan/stream"


def _json(body: dict | None) -> tuple[bytes | None, dict | None]:
    # json.dumps writes NaN/Infinity as tokens: the service answers 422 with a detail, as it
    # does for every other bad value.
    if body is None:
        return None, None
    return json.dumps(body).encode(), {"Content-Type": "application/json"}


def _answer(r: httpx.Response, model: type[_M]) -> _M:
    if r.status_code >= 400:
        try:
            data = r.json()
        except ValueError:
            data = {"detail": r.text}
        if not isinstance(data, dict):
            data = {"detail": r.text[:200]}
        raise errors.from_status(r.status_code, str(data.get("detail")), data.get("errors"))
    try:
        return model.model_validate(r.json())
    except ValueError as exc:  # not JSON, or not this answer (pydantic's ValidationError is one)
        raise errors.Unavailable(
            0, f"{r.request.url} answered {r.status_code} with no exoserve answer (is it exoserve?): {exc}"
        ) from exc


def plan_body(
    q: Iterable[float],
    target: Target,
    *,
    arm: models.Arm = "right",
    frame: models.Frame = "robot",
    objective: models.Objective = "min_pressure",
    stiffness_model: models.StiffnessModel = "full",
    hand_force: Iterable[float] | None = None,
    previous: dict | None = None,
    pressure_weight: float | None = None,
    deadline_ms: float | None = None,
    wearer: str | dict | None = None,
) -> dict:
    """The JSON body of a plan request (also one stream message); unset options left out.
    ``deadline_ms``: the plan's wall-clock limit [ms] (default the service's
    ``plan_deadline_ms``, at most its ``max_deadline_ms``; a plan stopped at it has status
    ``timed_out``). ``wearer``: the wearer's arm in the model, a profile name of the service's
    parameter file (``/v1/model`` wearer; ``"none"``: the empty exo) or a dict of wearer fields
    (body_mass [kg], height [m], support [0, 1], ...; over a ``profile``'s)."""
    if not isinstance(target, Mapping):
        raise errors.ArgumentError(
            "target must be a target dict (exoserve_client.band, direction, matrix or "
            f"min_stiffness), got {target!r}"
        )
    body: dict[str, Any] = {
        "arm": arm,
        "frame": frame,
        "q": vector(q, 4, "q"),
        "target": dict(target),
        "objective": objective,
        "stiffness_model": stiffness_model,
    }
    if hand_force is not None:
        body["hand_force"] = vector(hand_force, 3, "hand_force")
    if previous is not None:
        body["previous"] = previous
    if pressure_weight is not None:
        body["pressure_weight"] = number(pressure_weight, "pressure_weight")
    if deadline_ms is not None:
        body["deadline_ms"] = number(deadline_ms, "deadline_ms")
    return _with_wearer(body, wearer)


def _with_wearer(body: dict, wearer: str | dict | None) -> dict:
    """``body`` with ``wearer`` (a profile name or a dict of wearer fields) when one is given."""
    if wearer is not None:
        if not isinstance(wearer, str | dict):
            raise errors.ArgumentError(
                f"wearer must be a profile name or a dict of wearer fields, got {wearer!r}"
            )
        body["wearer"] = wearer if isinstance(wearer, str) else dict(wearer)
    return body


class _Base:
    def __init__(self, base_url: str, api_key: str | None) -> None:
        _check_connection(base_url, api_key)
        self.base_url = base_url.rstrip("/")
        self.api_key = api_key
        self.headers = {"X-API-Key": api_key} if api_key else {}

    @property
    def stream_url(self) -> str:
        return self.base_url.replace("http://", "ws://").replace("https://", "wss://") + STREAM_PATH


class Client(_Base):
    """A synchronous client (one connection pool; use ``with Client(...) as c``).

    Args:
        base_url: e.g. ``http://127.0.0.1:8000``.
        api_key: sent as ``X-API-Key`` when the service needs one.
        timeout: seconds (or an ``httpx.Timeout``) for each request.
        transport: an ``httpx`` transport to use instead of the network's.
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        api_key: str | None = None,
        timeout: float | httpx.Timeout = 10.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        super().__init__(base_url, api_key)
        self.timeout = timeout = _timeout(timeout)
        self._http = httpx.Client(
            base_url=self.base_url, headers=self.headers, timeout=timeout, transport=transport
        )

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _call(self, method: str, path: str, body: dict | None, model: type[_M]) -> _M:
        content, headers = _json(body)
        try:
            r = self._http.request(method, path, content=content, headers=headers)
        except httpx.TransportError as exc:
            raise errors.Unavailable(0, f"no answer from {self.base_url}: {exc}") from exc
        return _answer(r, model)

    def health(self) -> models.Health:
        """``GET /v1/health``: the service answers (no API key needed)."""
        return self._call("GET", "/v1/health", None, models.Health)

    def model(self) -> models.ModelInfo:
        """``GET /v1/model``: the arms, joints [rad], actuator [kPa] and the service's limits."""
        return self._call("GET", "/v1/model", None, models.ModelInfo)

    def kinematics(
        self,
        q: Iterable[float],
        arm: models.Arm = "right",
        frame: models.Frame = "robot",
        wearer: str | dict | None = None,
    ) -> models.Kinematics:
        """Hand position [m], Jacobian [m/rad] and gravity torques [N m] at angles q [rad]
        (``wearer``: as :func:`plan_body`'s, its arm's weight in the gravity torques)."""
        body = _with_wearer(_kinematics_body(q, arm, frame), wearer)
        return self._call("POST", "/v1/kinematics", body, models.Kinematics)

    def stiffness(
        self,
        q: Iterable[float],
        pressure_a: Iterable[float],
        pressure_b: Iterable[float],
        arm: models.Arm = "right",
        frame: models.Frame = "robot",
        stiffness_model: models.StiffnessModel = "full",
        hand_force: Iterable[float] | None = None,
        wearer: str | dict | None = None,
    ) -> models.Stiffness:
        """The stiffness [N/m] the hand feels at angles q [rad] with these bundle pressures
        [kPa] (and a hand load [N]; ``wearer``: as :func:`plan_body`'s)."""
        body = _stiffness_body(q, pressure_a, pressure_b, arm, frame, stiffness_model, hand_force)
        body = _with_wearer(body, wearer)
        return self._call("POST", "/v1/stiffness", body, models.Stiffness)

    def plan(self, q: Iterable[float], target: Target, **options: Any) -> models.Plan:
        """Pressures [kPa] for ``target`` at angles q [rad]; options as :func:`plan_body`."""
        _known_options(options, "plan")
        return self._call("POST", "/v1/plan", plan_body(q, target, **options), models.Plan)

    def plan_trajectory(
        self,
        points: Sequence[tuple[Iterable[float], Target]],
        fields: Sequence[str] | None = None,
        *,
        resume: bool = True,
        progress: Progress | None = None,
        **options: Any,
    ) -> models.Trajectory:
        """One plan per (q, target) point, in order; ``fields``: answer only these; options as
        :func:`plan_body` (``previous`` for the first point included).

        Offline work by default: ``deadline_ms="max"`` asks for the service's
        ``max_deadline_ms`` (``/v1/model`` limits, asked once), so the answers do not depend on
        how busy the service's machine is; pass a number [ms], or None for the service's
        ``plan_deadline_ms`` (a frame's). ``resume``: a request stopped at the service's time
        limit (``truncated``) is sent again from ``resume_from`` (with ``smooth``, from the
        last answer's pressures) until every point is planned; False returns it as it is.
        ``progress(done, total)``: called after each answer with the points planned so far and
        the points asked for (a trajectory planned in one request calls it once, at the end;
        one resumed after the service's time limit, after each part)."""
        points = _listed(points)
        _trajectory_body(points, fields, {**options, "deadline_ms": None})  # checked before any call
        if options.get("deadline_ms", "max") == "max":
            options["deadline_ms"] = self.max_deadline_ms()
        body = _trajectory_body(points, fields, options)
        answer = self._call("POST", "/v1/plan/trajectory", body, models.Trajectory)
        planned = list(answer.points)
        _report(progress, planned, points)
        while (more := _resumed(body, answer, planned, resume)) is not None:
            body = more
            answer = self._call("POST", "/v1/plan/trajectory", body, models.Trajectory)
            planned.extend(answer.points)
            _report(progress, planned, points)
        return _joined(answer, planned, resume)

    def guide(
        self,
        t: Iterable[float],
        q: Iterable[Iterable[float]],
        target: Target | Sequence[Target],
        *,
        valve_lead: bool = True,
        **options: Any,
    ) -> models.Trajectory:
        """Robot in charge, planned offline (``mode: "guide"``): a timed path of joint angles
        q [rad] at times t [s] (increasing, at least 3 points) with the guidance stiffness
        around each point (one direction or matrix target, or one per point); each point's
        pressures hold the arm there with the path's dynamics fed forward, and the answer's
        ``guide`` holds the commands to send (``valve_lead``: leading the valves' lag).
        Options as :meth:`plan_trajectory` (``deadline_ms="max"`` by default), and ``wearer``
        (a profile name of the service's parameter file, or a dict of its fields). A guided path
        is not resumed: an answer ``truncated`` at the service's time limit is returned as
        it is (send fewer points)."""
        body = _guide_body(t, q, target, valve_lead, {**options, "deadline_ms": None})
        if options.get("deadline_ms", "max") == "max":
            options["deadline_ms"] = self.max_deadline_ms()
        body = _guide_body(t, q, target, valve_lead, options)
        return self._call("POST", "/v1/plan/trajectory", body, models.Trajectory)

    def guide_hand(
        self,
        t: Iterable[float],
        hand: Iterable[Iterable[float]],
        target: Target | Sequence[Target],
        *,
        posture: Iterable[float] | None = None,
        valve_lead: bool = True,
        **options: Any,
    ) -> models.Trajectory:
        """:meth:`guide` along a timed path of hand positions [m] (in the request's ``frame``)
        instead of joint angles: the service turns them into joint angles by its inverse
        kinematics toward ``posture`` [rad] (the redundant joint's preference; default the
        middle of the actuation ranges), point after point, and answers them in
        ``guide.q`` [rad]. A point out of reach, or a jump of the joints between points, is
        refused (:class:`~exoserve_client.errors.InvalidRequest`, naming the point)."""
        body = _guide_body(
            t, hand, target, valve_lead, {**options, "deadline_ms": None}, posture=posture, by_hand=True
        )
        if options.get("deadline_ms", "max") == "max":
            options["deadline_ms"] = self.max_deadline_ms()
        body = _guide_body(t, hand, target, valve_lead, options, posture=posture, by_hand=True)
        return self._call("POST", "/v1/plan/trajectory", body, models.Trajectory)

    def max_deadline_ms(self) -> float | None:
        """The longest ``deadline_ms`` the service allows [ms] (asked once; None from a
        service that does not say)."""
        if not hasattr(self, "_max_deadline"):
            try:
                r = self._http.get("/v1/model")
            except httpx.TransportError as exc:
                raise errors.Unavailable(0, f"no answer from {self.base_url}: {exc}") from exc
            self._max_deadline = _max_deadline(r)
        return self._max_deadline

    def stream(
        self,
        max_retries: int = 5,
        *,
        slew: bool | Slew = False,
        max_rate: float | None = None,
        lead: bool = False,
    ) -> Stream:
        """A WebSocket stream of plans that reconnects (use ``with client.stream() as s``).

        ``slew=True`` (opt-in): ``stream.command`` (a :class:`~exoserve_client.slew.Slew`)
        follows the answers no faster than ``max_rate`` [kPa/s] per bundle, by default the
        service's valve rate (``GET /v1/model``'s ``actuator.valve_max_rate``, asked here);
        every message then carries ``t`` (the stream's clock [s], increasing) and the first
        message of each connection (a reconnect, a failover) carries the command as
        ``previous`` with objective smooth. A :class:`Slew` of your own (with ``start``) may be
        passed instead of True. ``lead=True`` (with ``slew=True``), for a rendering session's
        answers (valve leads): the slew bounds the valves' modelled pressure, with the
        service's ``actuator.valve_time_constant``, and lets the leads through
        (:mod:`exoserve_client.slew`).

        A call waits up to the client's ``timeout`` to connect and as long again for its
        answer, per try, and tries ``max_retries`` (>= 0) more times after a lost connection
        (with back-offs of 0.1-2 s): against a service that has stopped answering, a call can
        block for about (max_retries + 1) x 2 x timeout before it raises Unavailable. A
        frame loop that must not wait that long gives a short timeout and few retries."""
        command = _slew(slew, max_rate, lead, lambda: self.model().actuator)
        return Stream(self.stream_url, self.headers, _seconds(self.timeout), _retries(max_retries), command)


class AsyncClient(_Base):
    """The asynchronous client (``async with AsyncClient(...) as c``); the same calls,
    awaited."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        api_key: str | None = None,
        timeout: float | httpx.Timeout = 10.0,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        super().__init__(base_url, api_key)
        self.timeout = timeout = _timeout(timeout)
        self._http = httpx.AsyncClient(
            base_url=self.base_url, headers=self.headers, timeout=timeout, transport=transport
        )

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _call(self, method: str, path: str, body: dict | None, model: type[_M]) -> _M:
        content, headers = _json(body)
        try:
            r = await self._http.request(method, path, content=content, headers=headers)
        except httpx.TransportError as exc:
            raise errors.Unavailable(0, f"no answer from {self.base_url}: {exc}") from exc
        return _answer(r, model)

    async def health(self) -> models.Health:
        """``GET /v1/health``: the service answers (no API key needed)."""
        return await self._call("GET", "/v1/health", None, models.Health)

    async def model(self) -> models.ModelInfo:
        """``GET /v1/model``: the arms, joints [rad], actuator [kPa] and the service's limits."""
        return await self._call("GET", "/v1/model", None, models.ModelInfo)

    async def kinematics(
        self,
        q: Iterable[float],
        arm: models.Arm = "right",
        frame: models.Frame = "robot",
        wearer: str | dict | None = None,
    ) -> models.Kinematics:
        """Hand position [m], Jacobian [m/rad] and gravity torques [N m] at angles q [rad]
        (``wearer``: as :func:`plan_body`'s, its arm's weight in the gravity torques)."""
        body = _with_wearer(_kinematics_body(q, arm, frame), wearer)
        return await self._call("POST", "/v1/kinematics", body, models.Kinematics)

    async def stiffness(
        self,
        q: Iterable[float],
        pressure_a: Iterable[float],
        pressure_b: Iterable[float],
        arm: models.Arm = "right",
        frame: models.Frame = "robot",
        stiffness_model: models.StiffnessModel = "full",
        hand_force: Iterable[float] | None = None,
        wearer: str | dict | None = None,
    ) -> models.Stiffness:
        """The stiffness [N/m] the hand feels at angles q [rad] with these bundle pressures
        [kPa] (and a hand load [N]; ``wearer``: as :func:`plan_body`'s)."""
        body = _stiffness_body(q, pressure_a, pressure_b, arm, frame, stiffness_model, hand_force)
        body = _with_wearer(body, wearer)
        return await self._call("POST", "/v1/stiffness", body, models.Stiffness)

    async def plan(self, q: Iterable[float], target: Target, **options: Any) -> models.Plan:
        """Pressures [kPa] for ``target`` at angles q [rad]; options as :func:`plan_body`."""
        _known_options(options, "plan")
        return await self._call("POST", "/v1/plan", plan_body(q, target, **options), models.Plan)

    async def plan_trajectory(
        self,
        points: Sequence[tuple[Iterable[float], Target]],
        fields: Sequence[str] | None = None,
        *,
        resume: bool = True,
        progress: Progress | None = None,
        **options: Any,
    ) -> models.Trajectory:
        """One plan per (q, target) point, in order (see :meth:`Client.plan_trajectory`:
        ``deadline_ms="max"`` by default, ``resume``, ``progress``)."""
        points = _listed(points)
        _trajectory_body(points, fields, {**options, "deadline_ms": None})  # checked before any call
        if options.get("deadline_ms", "max") == "max":
            options["deadline_ms"] = await self.max_deadline_ms()
        body = _trajectory_body(points, fields, options)
        answer = await self._call("POST", "/v1/plan/trajectory", body, models.Trajectory)
        planned = list(answer.points)
        _report(progress, planned, points)
        while (more := _resumed(body, answer, planned, resume)) is not None:
            body = more
            answer = await self._call("POST", "/v1/plan/trajectory", body, models.Trajectory)
            planned.extend(answer.points)
            _report(progress, planned, points)
        return _joined(answer, planned, resume)

    async def guide(
        self,
        t: Iterable[float],
        q: Iterable[Iterable[float]],
        target: Target | Sequence[Target],
        *,
        valve_lead: bool = True,
        **options: Any,
    ) -> models.Trajectory:
        """Robot in charge, planned offline (see :meth:`Client.guide`)."""
        body = _guide_body(t, q, target, valve_lead, {**options, "deadline_ms": None})
        if options.get("deadline_ms", "max") == "max":
            options["deadline_ms"] = await self.max_deadline_ms()
        body = _guide_body(t, q, target, valve_lead, options)
        return await self._call("POST", "/v1/plan/trajectory", body, models.Trajectory)

    async def guide_hand(
        self,
        t: Iterable[float],
        hand: Iterable[Iterable[float]],
        target: Target | Sequence[Target],
        *,
        posture: Iterable[float] | None = None,
        valve_lead: bool = True,
        **options: Any,
    ) -> models.Trajectory:
        """Guidance along hand positions [m] (see :meth:`Client.guide_hand`)."""
        body = _guide_body(
            t, hand, target, valve_lead, {**options, "deadline_ms": None}, posture=posture, by_hand=True
        )
        if options.get("deadline_ms", "max") == "max":
            options["deadline_ms"] = await self.max_deadline_ms()
        body = _guide_body(t, hand, target, valve_lead, options, posture=posture, by_hand=True)
        return await self._call("POST", "/v1/plan/trajectory", body, models.Trajectory)

    async def max_deadline_ms(self) -> float | None:
        """The longest ``deadline_ms`` the service allows [ms] (asked once; None from a
        service that does not say)."""
        if not hasattr(self, "_max_deadline"):
            try:
                r = await self._http.get("/v1/model")
            except httpx.TransportError as exc:
                raise errors.Unavailable(0, f"no answer from {self.base_url}: {exc}") from exc
            self._max_deadline = _max_deadline(r)
        return self._max_deadline

    def stream(
        self,
        max_retries: int = 5,
        *,
        slew: bool | Slew = False,
        max_rate: float | None = None,
        lead: bool = False,
    ) -> AsyncStream:
        """A WebSocket stream of plans that reconnects (``async with client.stream() as s``);
        ``slew``, ``max_rate`` and ``lead`` as :meth:`Client.stream` (the valve rate and time
        constant are asked when the stream opens)."""
        stream = AsyncStream(self.stream_url, self.headers, _seconds(self.timeout), _retries(max_retries))
        if slew and not isinstance(slew, Slew) and (max_rate is None or lead):  # needs /v1/model
            stream._rate_from = self.model  # asked in __aenter__
            stream._slew_args = (max_rate, lead)
        else:  # (refuses lead without a slew; None without one)
            stream.command = _slew(slew, max_rate, lead, lambda: None)
        return stream


def _check_connection(base_url: Any, api_key: Any) -> None:
    """ArgumentError for a base URL or key the client cannot use (httpx's InvalidURL, the
    stream's InvalidURI, a header's UnicodeEncodeError, or an Unavailable for a URL without
    http:// before)."""
    if not isinstance(base_url, str) or not base_url.startswith(("http://", "https://")):
        raise errors.ArgumentError(f"base_url must start with http:// or https://, got {base_url!r}")
    try:
        url = httpx.URL(base_url)
    except httpx.InvalidURL as exc:
        raise errors.ArgumentError(f"base_url {base_url!r} is not a URL: {exc}") from None
    if not url.host or url.fragment or url.query:
        raise errors.ArgumentError(f"base_url must be http(s)://host[:port][/path], got {base_url!r}")
    if api_key is not None and (not isinstance(api_key, str) or not api_key.isascii()):
        raise errors.ArgumentError("api_key must be ASCII text (it is sent as the X-API-Key header)")


def _timeout(value: Any) -> float | httpx.Timeout:
    """A client's timeout checked: seconds (a finite number > 0) or an httpx.Timeout."""
    if isinstance(value, httpx.Timeout):
        return value
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not (math.isfinite(value) and value > 0)
    ):
        raise errors.ArgumentError(f"timeout must be seconds > 0 (or an httpx.Timeout), got {value!r}")
    return float(value)


def _retries(value: int) -> int:
    """``max_retries`` checked: a whole number >= 0 (-1 left a call without an answer to read)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise errors.ArgumentError(f"max_retries must be a whole number >= 0, got {value!r}")
    return value


def _seconds(timeout: float | httpx.Timeout) -> float:
    return float(timeout.read or 10.0) if isinstance(timeout, httpx.Timeout) else float(timeout)


def _kinematics_body(q: Iterable[float], arm: models.Arm, frame: models.Frame) -> dict:
    return {"arm": arm, "frame": frame, "q": vector(q, 4, "q")}


def _stiffness_body(
    q: Iterable[float],
    pressure_a: Iterable[float],
    pressure_b: Iterable[float],
    arm: models.Arm,
    frame: models.Frame,
    stiffness_model: models.StiffnessModel,
    hand_force: Iterable[float] | None,
) -> dict:
    body: dict[str, Any] = {
        "arm": arm,
        "frame": frame,
        "q": vector(q, 4, "q"),
        "pressure_a": vector(pressure_a, 4, "pressure_a"),
        "pressure_b": vector(pressure_b, 4, "pressure_b"),
        "stiffness_model": stiffness_model,
    }
    if hand_force is not None:
        body["hand_force"] = vector(hand_force, 3, "hand_force")
    return body


def _known_options(options: dict, call: str, extra: frozenset[str] = frozenset()) -> None:
    """ArgumentError naming an option ``call`` does not take (Python's own TypeError named
    plan_body(), which the caller never called)."""
    unknown = sorted(set(options) - _PLAN_OPTIONS - extra)
    if unknown:
        raise errors.ArgumentError(
            f"{call}() got unknown option(s) {unknown}; the options are {sorted(_PLAN_OPTIONS | extra)}"
        )


def _trajectory_body(points, fields, options: dict, by_hand: bool = False) -> dict:
    """The body of a trajectory request; a wrong argument is an :class:`ArgumentError` naming
    it (the point's index for a point). ``by_hand``: the points are (hand position [m],
    target) pairs (mode guide)."""
    _known_options(options, "plan_trajectory")
    body = plan_body([0.0] * 4, {"kind": "direction", "direction": [1, 0, 0], "stiffness": 1.0}, **options)
    for key in ("q", "target", "hand_force"):
        body.pop(key, None)
    if isinstance(points, str | bytes) or not hasattr(points, "__iter__"):
        raise errors.ArgumentError(f"points must be a sequence of (q, target) pairs, got {points!r}")
    body["points"] = []
    for i, point in enumerate(points):
        try:
            q, target = point
        except (TypeError, ValueError):
            raise errors.ArgumentError(
                f"points[{i}] must be a (q, target) pair: q 4 joint angles [rad], target a dict "
                f"such as exoserve_client.targets.band(...); got {point!r}"
            ) from None
        if not isinstance(target, dict):
            raise errors.ArgumentError(
                f"points[{i}]: the target must be a dict such as exoserve_client.targets.band(...), "
                f"got {target!r}"
            )
        if by_hand:
            body["points"].append({"hand": vector(q, 3, f"points[{i}].hand"), "target": dict(target)})
        else:
            body["points"].append({"q": vector(q, 4, f"points[{i}].q"), "target": dict(target)})
    if fields is not None:
        if isinstance(fields, str):
            raise errors.ArgumentError(f"fields must be a list of field names, not the string {fields!r}")
        body["fields"] = list(fields)
    return body


def _guide_body(
    t: Any, q: Any, target: Any, valve_lead: bool, options: dict, posture: Any = None, by_hand: bool = False
) -> dict:
    """The body of a guided trajectory (``mode: "guide"``); a wrong argument is an
    :class:`ArgumentError` naming it. ``by_hand``: q holds hand positions [m]."""
    q, times = _listed(q), _listed(t)
    name, what = ("hand", "hand positions [m]") if by_hand else ("q", "joint angles [rad]")
    if not isinstance(times, list) or not isinstance(q, list):
        raise errors.ArgumentError(f"t and {name} must be sequences: times [s] and {what}, one per point")
    if len(times) != len(q):
        raise errors.ArgumentError(
            f"t has {len(times)} times but {name} has {len(q)} points: give one t per point"
        )
    targets = list(target) if isinstance(target, list | tuple) else [target] * len(q)
    if len(targets) != len(q):
        raise errors.ArgumentError(f"{len(targets)} targets for {len(q)} points: give one, or one per point")
    if not isinstance(valve_lead, bool):
        raise errors.ArgumentError(f"valve_lead must be true or false, got {valve_lead!r}")
    body = _trajectory_body(list(zip(q, targets, strict=True)), None, options, by_hand)
    for i, (point, ti) in enumerate(zip(body["points"], times, strict=True)):
        point["t"] = vector([ti], 1, f"t[{i}]")[0]
    body["mode"] = "guide"
    body["valve_lead"] = valve_lead
    if posture is not None:
        body["posture"] = vector(posture, 4, "posture")
    return body


def _listed(points: Any) -> Any:
    """``points`` as a list when it is an iterable (a generator is read once), else as given
    (:func:`_trajectory_body` says what is wrong with it)."""
    if isinstance(points, str | bytes) or not hasattr(points, "__iter__"):
        return points
    return list(points)


# plan_body's keyword options (what a trajectory takes besides its points and fields)
_PLAN_OPTIONS = frozenset(
    {
        "arm",
        "frame",
        "objective",
        "stiffness_model",
        "hand_force",
        "previous",
        "pressure_weight",
        "deadline_ms",
        "wearer",
    }
)


def _max_deadline(r: httpx.Response) -> float | None:
    """``limits.max_deadline_ms`` [ms] of a ``/v1/model`` answer (None if it has none)."""
    info = _answer(r, models.ModelInfo)
    value = getattr(info.limits, "max_deadline_ms", None)
    return None if value is None else float(value)


def _resumed(body: dict, answer: models.Trajectory, planned: list, resume: bool) -> dict | None:
    """The request that resumes a truncated ``answer`` (None: nothing to resume).

    Raises:
        Unavailable: not one point was planned within the service's time limit."""
    if not resume or not answer.truncated:
        return None
    start = answer.resume_from or 0
    if start <= 0:
        raise errors.from_status(503, answer.message or "no point was planned within the time limit")
    body = {**body, "points": body["points"][start:]}
    if body.get("objective") == "smooth":
        last = planned[-1]
        last = last if isinstance(last, dict) else last.model_dump()
        if "pressure_a" not in last or "pressure_b" not in last:
            raise errors.ArgumentError(
                "to resume a smooth trajectory, fields must include pressure_a and pressure_b"
            )
        body["previous"] = {"pressure_a": list(last["pressure_a"]), "pressure_b": list(last["pressure_b"])}
    return body


def _report(progress: Progress | None, planned: Sequence, points: Sequence) -> None:
    """Tell ``progress`` how many of the trajectory's points are planned (None: no one)."""
    if progress is not None:
        progress(len(planned), len(points))


def _joined(answer: models.Trajectory, planned: list, resume: bool) -> models.Trajectory:
    """The last answer with every point planned (resumed requests joined)."""
    if not resume:
        return answer
    return answer.model_copy(update={"points": planned})


# Close codes of a refusal that asking again cannot change: the error each becomes.
_FINAL_CLOSES = {
    4401: (401, "missing or wrong API key"),
    4403: (403, "this Origin is not allowed: add it to the service's EXOSERVE_CORS_ORIGINS"),
    1009: (413, "the message is larger than the service's EXOSERVE_MAX_MESSAGE_BYTES"),
}


def _slew(slew: bool | Slew, max_rate: float | None, lead: bool, actuator) -> Slew | None:
    """The stream's Slew: the one given, else (slew=True) one at ``max_rate`` or the valve rate
    of ``actuator()`` (/v1/model's) [kPa/s], with ``lead`` the valves' time constant [s] too;
    None without slew."""
    if lead and not slew:
        raise errors.ArgumentError("lead=True bounds the slew's command: give slew=True (or a Slew) too")
    if isinstance(slew, Slew):
        if lead and slew.time_constant is None:
            raise errors.ArgumentError("lead=True needs a Slew with time_constant (the valves' lag [s])")
        return slew
    if not slew:
        return None
    if max_rate is not None and not lead:
        return Slew(max_rate)
    model = actuator()
    return Slew(
        max_rate if max_rate is not None else model.valve_max_rate,
        time_constant=model.valve_time_constant if lead else None,
    )


def _final_close(exc: BaseException) -> errors.ExoserveError | None:
    """The error of a stream closed for a reason a retry cannot change (else None: reconnect)."""
    code = getattr(getattr(exc, "rcvd", None), "code", None)
    if code not in _FINAL_CLOSES:
        return None
    status, detail = _FINAL_CLOSES[code]
    return errors.from_status(status, detail)


def _stream_error(answer: dict) -> errors.ExoserveError:
    err = answer["error"]
    return errors.from_status(int(answer.get("status_code", 422)), str(err.get("detail")), err.get("errors"))


class _StreamBase:
    """Shared state: a connection that reconnects with doubling back-off (0.1 s to 2 s) and
    resends the message it was sending; with a slew (``command``), ``t`` on every message and
    ``previous`` on the first of each connection."""

    BACKOFF = (0.1, 2.0)

    def __init__(
        self, url: str, headers: dict, timeout: float, max_retries: int, command: Slew | None = None
    ) -> None:
        self.url, self.headers, self.timeout, self.max_retries = url, headers, timeout, max_retries
        self.reconnects = 0  # how many times the connection was made again
        self.last_answer_at: float | None = None  # time.monotonic() of the last answer
        self._next_id = 0
        # The slewed command (None: the answers as they are, no t added).
        self.command: Slew | None = command
        self._rate_from: Any = None  # AsyncStream: the coroutine that asks /v1/model
        self._slew_args: tuple[float | None, bool] = (None, False)  # ... and the slew's max_rate, lead
        self._clock0 = time.monotonic()
        self._last_t = float("-inf")
        self._fresh = True  # the connection is new: its first message carries `previous`
        self._lead_said = False  # a slew without lead in a rendering session: warned once
        self.last_sent: str | None = None  # the JSON of the last message sent, as sent

    def _message(self, q, target, options: dict) -> tuple[dict, int]:
        """The message of ``Stream.plan``'s arguments: ``plan_body``'s options, ``t`` [s] and
        ``render`` (:func:`~exoserve_client.targets.render`: the arm's rendering session; it
        needs t, so without the caller's the stream's clock is sent, increasing)."""
        _known_options(options, "Stream.plan", frozenset({"t", "render"}))
        self._next_id += 1
        options = dict(options)
        t = options.pop("t", None)
        part = options.pop("render", None)
        msg = plan_body(q, target, **options)
        msg["id"] = self._next_id
        if part is not None:
            msg["render"] = dict(part)
            if t is None:
                t = self._clock()
        if t is not None:
            msg["t"] = number(t, "t")
        return msg, self._next_id

    def _clock(self) -> float:
        """The stream's clock [s], increasing from one call to the next."""
        self._last_t = max(time.monotonic() - self._clock0, self._last_t + 1e-6)
        return self._last_t

    def _text(self, msg: dict) -> tuple[str, float | None]:
        """What goes out on this attempt, and its t [s]: with a slew, ``t`` (the caller's, or
        the stream's clock, increasing) and, on a new connection with objective smooth and no
        previous of the caller's, the command as ``previous`` (the service's memory of this
        stream is gone after a reconnect or a failover)."""
        if self.command is None:
            self.last_sent = json.dumps(msg)
            return self.last_sent, msg.get("t")
        out = dict(msg)
        if "t" not in out:
            out["t"] = self._clock()
        if self._fresh and out.get("objective") == "smooth" and "previous" not in out and self.command.known:
            out["previous"] = self.command.previous()
        self.last_sent = json.dumps(out)
        return self.last_sent, float(out["t"])

    def _answered(self, answer: dict, t: float | None) -> None:
        self._fresh = False
        self.last_answer_at = time.monotonic()
        pa, pb = answer.get("pressure_a"), answer.get("pressure_b")
        if (
            self.command is not None
            and self.command.time_constant is None
            and answer.get("render") is not None
            and not self._lead_said
        ):
            self._lead_said = True
            warnings.warn(
                "a rendering session's answers are valve leads, which step further than the valve "
                "rate times the frame by design: a slew without lead=True cuts them (the band renders "
                "worse); pass stream(slew=True, lead=True) or Slew(..., time_constant=tau)",
                RuntimeWarning,
                stacklevel=4,
            )
        if self.command is not None and t is not None and pa is not None and pb is not None:
            try:
                self.command.follow(pa, pb, t)
            except ValueError:  # not 4 finite pressures a side: not followed
                pass

    def _backoff(self, attempt: int) -> float:
        return min(self.BACKOFF[0] * 2**attempt, self.BACKOFF[1])

    @property
    def age(self) -> float | None:
        """Seconds since the last answer (None before the first)."""
        return None if self.last_answer_at is None else time.monotonic() - self.last_answer_at


class Stream(_StreamBase):
    """``/v1/plan/stream``, synchronous. Errors in an answer raise and leave the stream open;
    a lost connection is made again (up to ``max_retries`` times a call), else
    :class:`~exoserve_client.errors.Unavailable`."""

    def __init__(
        self, url: str, headers: dict, timeout: float, max_retries: int, command: Slew | None = None
    ) -> None:
        super().__init__(url, headers, timeout, max_retries, command)
        self._ws: Any = None

    def __enter__(self) -> Self:
        try:
            self._connect()
        except OSError as exc:
            raise errors.Unavailable(0, f"no stream at {self.url}: {exc}") from exc
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _connect(self) -> None:
        from websockets.exceptions import InvalidStatus
        from websockets.sync.client import connect

        try:
            self._ws = connect(
                self.url, additional_headers=self.headers or None, open_timeout=self.timeout, max_size=2**22
            )
            self._fresh = True
        except InvalidStatus as exc:
            raise errors.from_status(exc.response.status_code, "the stream was refused") from exc

    def close(self) -> None:
        if self._ws is not None:
            self._ws.close()
            self._ws = None

    def plan(self, q: Iterable[float], target: Target, **options: Any) -> models.StreamPlan:
        from websockets.exceptions import ConnectionClosed

        msg, _ = self._message(q, target, options)
        t = None
        for attempt in range(self.max_retries + 1):
            try:
                if self._ws is None:
                    self._connect()
                    self.reconnects += 1
                text, t = self._text(msg)
                self._ws.send(text)
                answer = json.loads(self._ws.recv(timeout=self.timeout))
                break
            except (ConnectionClosed, OSError, TimeoutError) as exc:
                final = _final_close(exc)
                self.close()
                if final is not None:  # asking again gets the same refusal
                    raise final from exc
                if attempt == self.max_retries:
                    raise errors.Unavailable(
                        0, f"the stream did not answer after {attempt + 1} tries: {exc}"
                    ) from exc
                time.sleep(self._backoff(attempt))
        if "error" in answer:
            self.last_answer_at = time.monotonic()
            raise _stream_error(answer)
        self._answered(answer, t)
        return models.StreamPlan.model_validate(answer)


class AsyncStream(_StreamBase):
    """``/v1/plan/stream`` for asyncio (``async with client.stream() as s``)."""

    def __init__(
        self, url: str, headers: dict, timeout: float, max_retries: int, command: Slew | None = None
    ) -> None:
        super().__init__(url, headers, timeout, max_retries, command)
        self._ws: Any = None

    async def __aenter__(self) -> Self:
        if self.command is None and self._rate_from is not None:
            actuator = (await self._rate_from()).actuator
            max_rate, lead = self._slew_args
            self.command = _slew(True, max_rate, lead, lambda: actuator)
        try:
            await self._connect()
        except OSError as exc:
            raise errors.Unavailable(0, f"no stream at {self.url}: {exc}") from exc
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def _connect(self) -> None:
        from websockets.asyncio.client import connect
        from websockets.exceptions import InvalidStatus

        try:
            self._ws = await connect(
                self.url, additional_headers=self.headers or None, open_timeout=self.timeout, max_size=2**22
            )
            self._fresh = True
        except InvalidStatus as exc:
            raise errors.from_status(exc.response.status_code, "the stream was refused") from exc

    async def aclose(self) -> None:
        if self._ws is not None:
            await self._ws.close()
            self._ws = None

    async def plan(self, q: Iterable[float], target: Target, **options: Any) -> models.StreamPlan:
        from websockets.exceptions import ConnectionClosed

        msg, _ = self._message(q, target, options)
        t = None
        for attempt in range(self.max_retries + 1):
            try:
                if self._ws is None:
                    await self._connect()
                    self.reconnects += 1
                text, t = self._text(msg)
                await self._ws.send(text)
                answer = json.loads(await asyncio.wait_for(self._ws.recv(), self.timeout))
                break
            except (ConnectionClosed, OSError, TimeoutError) as exc:
                final = _final_close(exc)
                await self.aclose()
                if final is not None:  # asking again gets the same refusal
                    raise final from exc
                if attempt == self.max_retries:
                    raise errors.Unavailable(
                        0, f"the stream did not answer after {attempt + 1} tries: {exc}"
                    ) from exc
                await asyncio.sleep(self._backoff(attempt))
        if "error" in answer:
            self.last_answer_at = time.monotonic()
            raise _stream_error(answer)
        self._answered(answer, t)
        return models.StreamPlan.model_validate(answer)
