"""The HTTP layer: FastAPI app, schemas and routes. It only translates JSON <-> the library.

``create_app`` is imported on first use, so that the package's light modules (settings, the
lanes' fork server) can be imported without FastAPI and the model.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from exoserve.api.app import create_app

__all__ = ["create_app"]


def __getattr__(name: str) -> Any:
    if name == "create_app":
        from exoserve.api.app import create_app

        return create_app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
