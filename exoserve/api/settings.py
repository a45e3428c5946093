"""Service settings, from arguments or ``EXOSERVE_*`` environment variables (pydantic-settings)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

# Endpoints that may answer without the API key (settings.open_endpoints); /v1/health always does.
OpenEndpoint = Literal["metrics", "docs"]
OPEN_ENDPOINTS: tuple[OpenEndpoint, ...] = ("metrics", "docs")


class ServiceSettings(BaseSettings):
    """How the HTTP service runs. Every field can be set as ``EXOSERVE_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="EXOSERVE_", extra="ignore")

    host: str = Field("127.0.0.1", description="interface to bind")
    port: int = Field(8000, ge=0, le=65535, description="TCP port")
    workers: int = Field(1, ge=1, le=64, description="worker processes (each builds its own model)")
    config: Path | None = Field(None, description="model parameter TOML; default: the packaged one")
    api_key: SecretStr | None = Field(
        None,
        description="if set, every endpoint needs header X-API-Key (the stream: or ?api_key=) but "
        "/v1/health and those named in open_endpoints",
    )
    open_endpoints: Annotated[list[OpenEndpoint], NoDecode] = Field(
        default_factory=lambda: list(OPEN_ENDPOINTS),
        description="with an api_key, the endpoints that still answer without it (comma-separated, "
        "empty for none): metrics (/metrics, for a scraper inside the network) and docs (/docs and "
        "/openapi.json: the schema holds no secret). Closed ones take X-API-Key or ?api_key=",
    )
    api_key_file: Path | None = Field(
        None, description="read the API key from this file (first line; keeps it out of ps and env)"
    )
    max_connections: int = Field(
        512,
        ge=1,
        description="most HTTP requests in flight per worker (/v1/health, /metrics and streams not "
        "counted); beyond, 503 with Retry-After",
    )
    max_streams: int = Field(
        512,
        ge=1,
        description="most WebSocket streams open per worker (not counted in max_connections); "
        "beyond, a new stream is closed with code 1013 (try again later)",
    )
    head_timeout: float = Field(
        10.0,
        gt=0,
        description="seconds a client has to send a request's line and headers, from connecting "
        "or from the previous answer; then 408 and the connection closes (slow clients)",
    )
    body_timeout: float = Field(
        30.0, gt=0, description="seconds a client has to send the body it announced; then 408"
    )
    max_head_bytes: int = Field(
        16 * 1024, ge=1024, description="largest request line + headers [bytes]; over it, 431"
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="comma-separated origins allowed by CORS (Unity WebGL)"
    )
    max_body_bytes: int = Field(
        4 * 1024 * 1024, ge=1024, description="largest /v1/plan/trajectory body [bytes]; over it, 413"
    )
    max_message_bytes: int = Field(
        64 * 1024,
        ge=1024,
        description="largest body of /v1/plan, /v1/kinematics and /v1/stiffness and largest stream "
        "message [bytes] (one request is well under 2 KiB); over it, 413 or close code 1009",
    )
    max_trajectory_points: int = Field(10_000, ge=1, description="most points in one trajectory")
    max_wearer_models: int = Field(
        8,
        ge=1,
        le=256,
        description="models kept per process for requests with a wearer other than the default "
        "(least recently used dropped; each is built once, a few milliseconds)",
    )
    max_request_cost: float = Field(
        20_000.0,
        gt=0,
        description="most planning work in one trajectory request, in work units (one unit is "
        "about 0.1 ms of one core, an assumed upper bound measured by bench/bench_costs.py; a "
        "min_pressure band point is 1, see /v1/model's point_costs): checked before planning",
    )
    max_request_seconds: float = Field(
        5.0,
        gt=0,
        description="longest one trajectory request may plan [s] (assumed: what a haptic client "
        "waits for; some points cost more than their work units, e.g. smooth points far from "
        "the one before), counted from the request's arrival in the worker (reading its body "
        "and handing it to a trajectory process included); then the answer holds the points "
        "planned so far, marked truncated, with the index to resume from",
    )
    plan_deadline_ms: float = Field(
        50.0,
        gt=0,
        le=60_000,
        description="wall-clock limit of every plan [ms] (a single plan, a stream message, each "
        "trajectory point; assumed: a few frames of a 90 Hz headset); a request may ask for a "
        "shorter one, or a longer one up to max_deadline_ms (deadline_ms). A plan stopped at it "
        "answers at once with status timed_out",
    )
    max_deadline_ms: float = Field(
        10_000.0,
        gt=0,
        le=600_000,
        description="longest deadline a request may ask for with deadline_ms [ms] (offline work: "
        "trajectories planned for later, batch helpers; assumed: a plan that needs more than 10 s "
        "is not worth waiting for). A plan given a deadline it never reaches gives the same "
        "answer on an idle and on a loaded machine. Never below plan_deadline_ms (the larger of "
        "the two counts)",
    )
    deadline_margin_ms: float = Field(
        2.0,
        ge=0,
        le=1_000,
        description="how long past a plan's deadline [ms] the worker waits for the lane planning "
        "it (a single plan, a stream frame) before it answers at once itself with the "
        "timed_out answer that moves no further than the valves do in one frame, and cancels "
        "the lane's work (assumed: a few ms, what an answer built by the lane takes to reach "
        "the worker on a busy machine)",
    )
    realtime_loop: Literal["when_permitted", "off"] = Field(
        "when_permitted",
        description="whether each worker's event loop thread (which parses requests and sends "
        "every answer, the worker's own at the deadline included, but plans nothing) runs under "
        "the real-time policy SCHED_RR at priority 1, so that a machine whose cores are all busy "
        "does not delay answers: when_permitted (root, CAP_SYS_NICE, or RLIMIT_RTPRIO >= 1; "
        "otherwise the normal policy, logged) or off. Lanes and every process or thread started "
        "from the loop keep the normal policy; /metrics says whether it is in effect "
        "(exoserve_realtime_loop)",
    )
    realtime_loop_cpu_share: float = Field(
        0.5,
        gt=0,
        le=1,
        description="the real-time event loop's CPU budget [fraction of one core over 0.25 s]: "
        "above it (a flood of requests) the loop goes back to the normal policy until it has "
        "stayed within it for 5 s (assumed: the loop of a busy worker used about 0.1 of a core "
        "under 2 streams at 90 Hz and 2 clients of single plans)",
    )
    stream_lanes: int = Field(
        2,
        ge=1,
        le=16,
        description="lanes planning the WebSocket stream's frames per worker, apart from the "
        "HTTP plans' (each frame goes to the least busy; each builds its own model)",
    )
    lanes: Literal["processes", "threads"] = Field(
        "processes",
        description="where the interactive lane (single plans, kinematics, stiffness) and the "
        "stream lanes plan: processes of their own (no interpreter lock shared with the event "
        "loop, so health and the stream answer within milliseconds whatever plans; ~10 MB of "
        "its own each, forked from a server that imported the service once) or threads of the "
        "worker (less memory; a heavy plan then delays health and the stream)",
    )
    bulk_processes: int = Field(
        max(1, min(4, os.cpu_count() or 1)),
        ge=1,
        le=16,
        description="trajectory processes per worker (default: one per core, at most 4; each "
        "plans one trajectory at a time at a lower CPU priority than the interactive lanes)",
    )
    viewer: bool = Field(
        False, description="also serve the browser viewer (exoserve view) of the last plan per arm"
    )
    viewer_port: int = Field(8080, ge=0, le=65535, description="the viewer's TCP port")
    viewer_stale_s: float = Field(
        1.0,
        gt=0,
        description="the viewer shows the last plan as stale (grey, with its age) once no plan has "
        "come for this long [s] (assumed: a VR client plans every frame)",
    )
    access_log: bool = Field(True, description="one JSON line per request on the exoserve.access logger")
    log_level: Literal["critical", "error", "warning", "info", "debug", "trace"] = Field(
        "info", description="uvicorn log level"
    )

    @property
    def deadline_limit_ms(self) -> float:
        """The longest ``deadline_ms`` a request may ask for [ms]: ``max_deadline_ms``, never
        below ``plan_deadline_ms``."""
        return max(self.max_deadline_ms, self.plan_deadline_ms)

    @model_validator(mode="after")
    def _key(self) -> ServiceSettings:
        if self.api_key_file is not None:
            try:
                text = self.api_key_file.read_text("utf-8").splitlines()
            except OSError as exc:
                raise ValueError(f"cannot read api_key_file {self.api_key_file}: {exc.strerror}") from None
            from_file = text[0].strip() if text else ""
            # (this check runs again on settings it made: the key it read from the file is not a
            # second key; pydantic-settings validated the environment's twice in the lanes'
            # fork server, and every start logged "not both")
            if self.api_key is not None and self.api_key.get_secret_value() != from_file:
                raise ValueError("give api_key or api_key_file, not both")
            self.api_key = SecretStr(from_file)
        if self.viewer and self.workers > 1:
            raise ValueError("the viewer runs in one worker: use --workers 1 with --viewer")
        if self.api_key is not None and not self.api_key.get_secret_value():
            raise ValueError("the API key is empty: unset EXOSERVE_API_KEY (no key) or give a non-empty key")
        return self

    @field_validator("cors_origins", "open_endpoints", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        if isinstance(v, str):
            return [o.strip() for o in v.split(",") if o.strip()]
        return v


# EXOSERVE_* variables that are not service settings: read by clients and tests (a deployed
# service's URL for the smoke test and the C# harness), and the build's source commit (the
# Docker image's, reported by /metrics' exoserve_build_info).
CLIENT_VARIABLES = frozenset({"EXOSERVE_URL", "EXOSERVE_BUILD_COMMIT"})


def unknown_variables(environ: dict[str, str]) -> list[str]:
    """EXOSERVE_* variables in ``environ`` that name no setting, each with the nearest setting
    (a misspelt EXOSERVE_WORKER would otherwise be ignored silently)."""
    import difflib

    known = {f"EXOSERVE_{name.upper()}" for name in ServiceSettings.model_fields} | CLIENT_VARIABLES
    out = []
    for var in sorted(v for v in environ if v.startswith("EXOSERVE_") and v not in known):
        near = difflib.get_close_matches(var, sorted(known), n=1)
        out.append(f"{var} (did you mean {near[0]}?)" if near else var)
    return out
