"""One exception class per kind of failure, all :class:`ExoserveError`."""

from __future__ import annotations


class ExoserveError(Exception):
    """A call did not give an answer. ``status_code`` is the HTTP status (0: no answer at
    all), ``detail`` what the service said to fix."""

    def __init__(self, status_code: int, detail: str, errors: list | None = None) -> None:
        self.status_code, self.detail, self.errors = status_code, detail, errors
        super().__init__(f"{status_code}: {detail}" if status_code else detail)


class AuthError(ExoserveError):
    """401: a missing or wrong API key (close code 4401 on the stream)."""


class TooLarge(ExoserveError):
    """413: the body is larger than the service accepts (split the trajectory)."""


class InvalidRequest(ExoserveError):
    """422 (and other 4xx): the request is not valid; ``detail`` says what to fix."""


class ArgumentError(ExoserveError, ValueError):
    """A call's argument is wrong, found before anything was sent (``status_code`` 0):
    ``detail`` names the argument and what to give instead. Also a ``ValueError``."""

    def __init__(self, detail: str) -> None:
        super().__init__(0, detail)


class Unavailable(ExoserveError):
    """No answer: the service is down, overloaded (503) or did not answer in time."""


def from_status(status_code: int, detail: str, errors: list | None = None) -> ExoserveError:
    """The exception class for an HTTP error status."""
    cls: type[ExoserveError]
    if status_code == 401:
        cls = AuthError
    elif status_code == 413:
        cls = TooLarge
    elif status_code in (502, 503, 504) or status_code >= 500:
        cls = Unavailable
    else:
        cls = InvalidRequest
    return cls(status_code, detail, errors)
