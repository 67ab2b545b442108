"""Log lines that no input can flood: `protocol.links.logs`, shared with the stand-ins.
`LogLimiter` stays importable from here."""

from protocol.links.logs import LogLimiter

__all__ = ["LogLimiter"]
