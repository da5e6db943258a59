"""Persistence (layer: backend app): the ORM models, the engine and the migrations."""

from backend.app.db.database import Database
from backend.app.db.models import Base

__all__ = ["Base", "Database"]
