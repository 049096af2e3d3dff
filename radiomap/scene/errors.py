"""The scene error type, shared by the scene model and its file formats."""
from __future__ import annotations

__all__ = ["SceneError"]


class SceneError(ValueError):
    """A scene file or scene argument is invalid; the message names the file and field."""
