"""exoserve-client: a light client of the exoserve HTTP API and its WebSocket stream.

>>> from exoserve_client import Client, band
>>> with Client("http://127.0.0.1:8000") as c:                    # doctest: +SKIP
...     plan = c.plan([0.7, 0.26, 0.78, 0.17], band([0.35, -0.25, -0.75], 100.0))
...     plan.status, plan.pressure_a

Depends on httpx, websockets and pydantic only (NumPy arrays are accepted, not required).
"""

from exoserve_client.client import AsyncClient, AsyncStream, Client, Stream, plan_body
from exoserve_client.errors import (
    ArgumentError,
    AuthError,
    ExoserveError,
    InvalidRequest,
    TooLarge,
    Unavailable,
)
from exoserve_client.models import (
    Health,
    Kinematics,
    ModelInfo,
    Plan,
    Status,
    Stiffness,
    StreamError,
    StreamPlan,
    Trajectory,
)
from exoserve_client.slew import Slew
from exoserve_client.targets import Target, band, direction, matrix, min_stiffness, render, vector

__version__ = "0.1.0"
__all__ = [
    "ArgumentError",
    "AsyncClient",
    "AsyncStream",
    "AuthError",
    "Client",
    "ExoserveError",
    "Health",
    "InvalidRequest",
    "Kinematics",
    "ModelInfo",
    "Plan",
    "Slew",
    "Status",
    "Stiffness",
    "Stream",
    "StreamError",
    "StreamPlan",
    "Target",
    "TooLarge",
    "Trajectory",
    "Unavailable",
    "band",
    "direction",
    "matrix",
    "min_stiffness",
    "render",
    "plan_body",
    "vector",
]
