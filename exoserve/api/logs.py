"""One log format for the whole server: a JSON object per line, with a UTC timestamp.

Every logger (uvicorn's, the bulk process's, ``exoserve.access``) writes through
:class:`JsonFormatter`; the access lines add the request's fields (method, path, status,
duration, client, request id). :func:`log_config` is the ``logging.config`` dictionary that
``exoserve serve`` hands to uvicorn.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging

# LogRecord attributes that are not extra fields of a line.
_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", (), None))) | {"message", "asctime", "color_message"}


class JsonFormatter(logging.Formatter):
    """``{"time": "2026-12-13T22:15:46.123Z", "level": "info", "logger": ..., "message": ...,
    <extra fields>}``."""

    def format(self, record: logging.LogRecord) -> str:
        t = _dt.datetime.fromtimestamp(record.created, _dt.UTC)
        line = {
            "time": t.strftime("%Y-%m-%dT%H:%M:%S.") + f"{t.microsecond // 1000:03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
        }
        for key, value in vars(record).items():
            if key not in _STANDARD and not key.startswith("_"):
                line[key] = value
        if record.exc_info:
            line["exception"] = self.formatException(record.exc_info)
        return json.dumps(line, default=str)


def log_config(level: str = "info") -> dict:
    """The logging configuration: every logger through one JSON handler on standard output,
    API keys redacted (uvicorn logs the stream's URL with its query string)."""
    handler = {
        "class": "logging.StreamHandler",
        "formatter": "json",
        "stream": "ext://sys.stdout",
        "filters": ["redact_keys"],
    }
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "formatters": {"json": {"()": "exoserve.api.logs.JsonFormatter"}},
        "filters": {"redact_keys": {"()": "exoserve.api.middleware.RedactKeys"}},
        "handlers": {"default": handler},
        "loggers": {
            "uvicorn": {"handlers": ["default"], "level": level.upper(), "propagate": False},
            "uvicorn.error": {"level": level.upper()},
            "uvicorn.access": {"handlers": [], "level": "WARNING", "propagate": False},
            "exoserve": {"handlers": ["default"], "level": "INFO", "propagate": False},
        },
    }
