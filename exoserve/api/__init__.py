"""The HTTP layer: FastAPI app, schemas and routes. It only translates JSON <-> the library."""

from exoserve.api.app import create_app

__all__ = ["create_app"]
