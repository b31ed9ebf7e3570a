"""The app's refusals: each carries the HTTP status that says why and a one-line message for the user."""

from __future__ import annotations


class AppError(Exception):
    """A request the app refuses; ``str(error)`` is one line, ``status`` the HTTP status."""

    status = 400

    def __init__(self, message: str, *, status: int | None = None) -> None:
        super().__init__(" ".join(str(message).split()))
        if status is not None:
            self.status = status


class NotFound(AppError):
    status = 404


class Conflict(AppError):
    status = 409
