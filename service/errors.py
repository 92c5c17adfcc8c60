"""The one exception a client request can cause, carrying the HTTP status and the offending field.

It subclasses `model.errors.TinyPoseError`, so the `tinypose predict --model` path prints it as one line
like every other user error, while the app turns it into a JSON error body with the right status.
"""

from __future__ import annotations

from model.errors import TinyPoseError


class RequestError(TinyPoseError):
    """A bad request: `status` is the HTTP status to answer, `field` the request field at fault (or None)."""

    def __init__(self, status: int, message: str, field: str | None = None) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.status = status
        self.message = message
        self.field = field


class OverloadedError(TinyPoseError):
    """The inference queue is full: the client should retry after `retry_after_s` seconds."""

    def __init__(self, retry_after_s: int) -> None:
        super().__init__(f"server overloaded, retry after {retry_after_s} s")
        self.retry_after_s = retry_after_s
