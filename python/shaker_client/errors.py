"""The client's exceptions: each carries the daemon's own message when the daemon said no."""

from __future__ import annotations

from typing import Any, Optional


class ShakerError(Exception):
    """Anything that went wrong talking to the daemon."""


class DaemonError(ShakerError):
    """The daemon answered ``success: false``: ``msg`` is its message, word for word.

    ``method`` is the request's method and ``reply`` the whole reply line as parsed.
    """

    def __init__(self, msg: str, method: Optional[str] = None, reply: Optional[dict] = None):
        super().__init__(msg)
        self.msg = msg
        self.method = method
        self.reply = reply or {"success": False, "msg": msg}


class Refused(DaemonError):
    """The daemon refused the caller: no or a wrong token, a role too low, a unix peer it does
    not know, too many connections (the message starts with ``refused``)."""


class ConnectionFailed(ShakerError, ConnectionError):
    """The daemon cannot be reached, or the connection broke before a reply came."""


class SchemaError(ShakerError, ValueError):
    """A message does not match the API's schema (docs/api-schema.json); ``path`` says where."""

    def __init__(self, message: str, path: str = "$", value: Any = None):
        super().__init__(f"{path}: {message}")
        self.path = path
        self.value = value


def from_reply(reply: dict, method: Optional[str]) -> DaemonError:
    """The exception for a ``success: false`` reply."""
    msg = str(reply.get("msg", ""))
    cls = Refused if msg.startswith("refused") else DaemonError
    return cls(msg, method=method, reply=reply)
