"""Shared FastAPI dependencies as typed ``Annotated`` aliases (layer: backend app)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from backend.app.settings import Settings


def get_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


SettingsDep = Annotated[Settings, Depends(get_settings)]
