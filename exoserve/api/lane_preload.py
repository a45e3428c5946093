"""Imported by the lane processes' fork server (:mod:`exoserve.api.fork_server`): the service's
modules, and a warm :class:`~exoserve.api.service.Service` built from the settings the worker
passed in :data:`~exoserve.api.fork_server.SETTINGS_VARIABLE`.

Lanes forked from the server use :data:`SERVICE` when their settings match :data:`KEY`.
Nothing here may stop the fork server: a preload that fails leaves :data:`SERVICE` None (the
lane then builds its own, and reports the error if it fails again).
"""

from __future__ import annotations

import gc
import json
import logging
import os
from typing import Any

from exoserve.api import lane_work  # noqa: F401  (the lanes' modules, imported once)
from exoserve.api.fork_server import SETTINGS_VARIABLE

KEY: str | None = os.environ.get(SETTINGS_VARIABLE)
SERVICE: Any = None


def _build() -> None:
    global SERVICE
    if KEY is None:
        return
    try:
        from exoserve.api.lane_work import warm_up
        from exoserve.api.service import Service
        from exoserve.api.settings import ServiceSettings

        # The key is no lane's business (settings_key leaves it out): given here as None, not
        # read again from the environment's EXOSERVE_API_KEY_FILE (whose check, run twice on
        # these settings, refused "both" at every start before ServiceSettings._key allowed it)
        keyless = {**json.loads(KEY), "api_key": None, "api_key_file": None}
        service = Service(ServiceSettings.model_validate(keyless))
        warm_up(service)
        SERVICE = service
    except Exception:  # the lane builds its own service and says what is wrong
        logging.getLogger("exoserve.lanes").exception("the lanes' fork server could not build the service")
    gc.collect()
    gc.freeze()  # shared with the lanes until written: out of the collector's sight


_build()
