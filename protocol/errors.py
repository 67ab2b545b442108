"""The one error type of every contract in `protocol`.

    ProtocolError (ValueError)
    ├── ScenarioError   a scenario file or a file it references is malformed
    └── MessageError    a wire payload (Zenoh JSON, MAVLink) is malformed

Every error names *where* the problem is (a field path such as
``buildings[3].box`` or a key expression) and *what* the bad value was, so that
a CLI can print one line and a daemon can log and count it.
"""

from __future__ import annotations

__all__ = ["ProtocolError", "ScenarioError", "MessageError", "fmt_value"]


def fmt_value(value: object, limit: int = 60) -> str:
    """A short repr of a bad value, safe to put in one log line."""
    text = repr(value)
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


class ProtocolError(ValueError):
    """A contract was broken. ``path`` locates the problem; ``str()`` is one line."""

    def __init__(self, path: str, message: str) -> None:
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}" if path else message)


class ScenarioError(ProtocolError):
    """A scenario file (or a mesh / GeoJSON / CityJSON it references) is malformed."""


class MessageError(ProtocolError):
    """A payload received over a link is malformed."""
