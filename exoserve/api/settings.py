"""Service settings, from arguments or ``EXOSERVE_*`` environment variables (pydantic-settings)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


class ServiceSettings(BaseSettings):
    """How the HTTP service runs. Every field can be set as ``EXOSERVE_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="EXOSERVE_", extra="ignore")

    host: str = Field("127.0.0.1", description="interface to bind")
    port: int = Field(8000, ge=0, le=65535, description="TCP port")
    workers: int = Field(1, ge=1, le=64, description="worker processes (each builds its own model)")
    config: Path | None = Field(None, description="model parameter TOML; default: the packaged one")
    api_key: SecretStr | None = Field(
        None, description="if set, every endpoint but /v1/health needs header X-API-Key"
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="comma-separated origins allowed by CORS (Unity WebGL)"
    )
    max_body_bytes: int = Field(4 * 1024 * 1024, ge=1024, description="largest request body [bytes]")
    max_trajectory_points: int = Field(10_000, ge=1, description="most points in one trajectory")
    max_request_cost: float = Field(
        20_000.0,
        gt=0,
        description="most planning work in one trajectory request, in work units (a min_pressure "
        "band point is 1, about 0.1-0.2 ms; smooth x10): bounds how long one request computes",
    )
    access_log: bool = Field(True, description="one JSON line per request on the exoserve.access logger")
    log_level: str = Field("info", description="uvicorn log level")

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        if isinstance(v, str):
            return [o.strip() for o in v.split(",") if o.strip()]
        return v
