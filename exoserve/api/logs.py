"""One log format for the whole server: a JSON object per line, with a UTC timestamp.

Every logger (uvicorn's, the bulk process's, ``exoserve.access``) writes through
:class:`JsonFormatter`; the access lines add the request's fields (method, path, status,
duration, client, request id). :func:`log_config` is the ``logging.config`` dictionary that
``exoserve serve`` hands to uvicorn.

No API key reaches a line: :class:`RedactKeys` (on the one handler) and the formatter replace the
value of every ``name=value`` pair whose name, percent-decoded (repeatedly) and compared without
case, ``-``/``_`` or spaces, is ``api_key``, ``apikey`` or ``x-api-key`` by ``***`` — in the
message, its arguments and any exception text. uvicorn's own ``"WebSocket /v1/plan/stream?...
[accepted]"`` lines carry the raw query string (``?api%5Fkey=...`` too): they are redacted after
decoding, like every other line.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import re
from urllib.parse import unquote_plus

# LogRecord attributes that are not extra fields of a line.
_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", (), None))) | {"message", "asctime", "color_message"}


# A URL's query string in a line: from a "?" to the next space or double quote (uvicorn writes a
# double quote of the path as %22), parsed as the server parses it (parameters split at "&").
_QUERY = re.compile(r'\?([^\s"]*)')
# Elsewhere (an exception's text, say): name=value words.
_WORD = re.compile(r"([^\s&;?#\"'<>=,()\[\]{}]+)(=[^\s&\"'<>]*)?")
_KEY_NAMES = frozenset({"apikey", "xapikey"})
_SPELLING = re.compile(r"[\s_\-]+")
REDACTED = "***"


def _key_name(name: str) -> tuple[bool, bool]:
    """(whether ``name``, percent-decoded until nothing changes, names an API key; whether the
    decoded name itself holds an "=", as in ``api_key%3Dvalue``)."""
    decoded = name
    for _ in range(8):  # api%255Fkey -> api%5Fkey -> api_key
        again = unquote_plus(decoded, errors="replace")
        if again == decoded:
            break
        decoded = again
    head, eq, _ = decoded.partition("=")
    return _SPELLING.sub("", head).lower() in _KEY_NAMES, bool(eq)


def _redact_pair(part: str) -> str:
    name, eq, _ = part.partition("=")
    is_key, encoded_eq = _key_name(name)
    if not is_key or not (eq or encoded_eq):
        return part  # not a key, or a bare name without a value
    return f"{name}={REDACTED}" if eq else f"api_key={REDACTED}"


def _redact_query(match: re.Match[str]) -> str:
    return "?" + "&".join(_redact_pair(part) for part in match.group(1).split("&"))


def _redact_word(match: re.Match[str]) -> str:
    word = match.group(0)
    return _redact_pair(word) if ("=" in word or "%" in word) else word


def redact(text: str) -> str:
    """``text`` with the value of every API-key parameter replaced by ``***`` (see the module's
    docstring); text without one is returned as it is."""
    if "key" not in text.lower() and "%" not in text:  # the common case: nothing to decode
        return text
    return _WORD.sub(_redact_word, _QUERY.sub(_redact_query, text))


class RedactKeys(logging.Filter):
    """A ``logging`` filter that redacts API keys (:func:`redact`) in a record's message and
    exception text; it never drops a record."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        clean = redact(message)
        if clean != message:
            record.msg, record.args = clean, ()
        if record.exc_info and not record.exc_text:
            record.exc_text = logging.Formatter().formatException(record.exc_info)
        if record.exc_text:
            record.exc_text = redact(record.exc_text)
        return True


class JsonFormatter(logging.Formatter):
    """``{"time": "2026-12-13T22:15:46.123Z", "level": "info", "logger": ..., "message": ...,
    <extra fields>}``."""

    def format(self, record: logging.LogRecord) -> str:
        t = _dt.datetime.fromtimestamp(record.created, _dt.UTC)
        line = {
            "time": t.strftime("%Y-%m-%dT%H:%M:%S.") + f"{t.microsecond // 1000:03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": redact(record.getMessage()),
        }
        for key, value in vars(record).items():
            if key not in _STANDARD and not key.startswith("_"):
                line[key] = redact(value) if isinstance(value, str) else value
        if record.exc_text:
            line["exception"] = redact(record.exc_text)
        elif record.exc_info:
            line["exception"] = redact(self.formatException(record.exc_info))
        return json.dumps(line, default=str)


def log_config(level: str = "info") -> dict:
    """The logging configuration: every logger (the root logger too, so that a library's
    warning goes the same way) through one JSON handler on standard output, API keys redacted
    (uvicorn logs the stream's URL with its query string)."""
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
        "filters": {"redact_keys": {"()": "exoserve.api.logs.RedactKeys"}},
        "handlers": {"default": handler},
        "root": {"handlers": ["default"], "level": "WARNING"},
        "loggers": {
            "uvicorn": {"handlers": ["default"], "level": level.upper(), "propagate": False},
            "uvicorn.error": {"level": level.upper()},
            "uvicorn.access": {"handlers": [], "level": "WARNING", "propagate": False},
            "exoserve": {"handlers": ["default"], "level": "INFO", "propagate": False},
        },
    }
