"""The application factory uvicorn's workers call (``exoserve.api.factory:create_app``).

A light module: it reads the settings from the environment, starts the lanes' fork server
(:mod:`exoserve.api.fork_server`) so that its preload imports the service and builds the lanes'
model on another core, and only then imports the application (FastAPI, the model) itself. A
worker is then ready about when its lanes are, rather than after both in turn.
"""

from __future__ import annotations

from typing import Any


def create_app() -> Any:
    """The FastAPI application of this worker, with its settings from ``EXOSERVE_*``."""
    from exoserve.api import fork_server
    from exoserve.api.settings import ServiceSettings

    settings = ServiceSettings()
    if settings.lanes == "processes":
        fork_server.start(settings)
    from exoserve.api.app import create_app as build

    return build(settings)
