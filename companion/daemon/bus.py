"""The companion's publish / subscribe transport: a small interface and two implementations.

    Bus
    ├── ZenohBus      over an eclipse-zenoh 1.x session (the real network)
    └── InMemoryBus   buses of one InMemoryNetwork, in-process, for fast unit tests

A bus publishes bytes on a key, calls ``handler(key, payload)`` for every sample on a
subscribed key expression, declares liveliness tokens and reports other tokens'
appearance (``handler(key, True)``) and withdrawal (``handler(key, False)``). With
``history=True`` a liveliness subscriber first hears every token already alive.
``close()`` withdraws the bus's tokens (their subscribers see the delete) and ends
its subscriptions.

Handlers run on the transport's own threads (Zenoh's callback threads; the caller's
thread for the in-memory bus) and must never block: the daemon's handlers put the
sample on a queue and return (zenoh-python's callback rule).

Key expressions follow Zenoh: ``*`` matches one chunk, ``**`` any number of chunks.
The in-memory bus matches with ``zenoh.KeyExpr.intersects`` itself, so both buses
route the same keys.

`zenoh_config` builds the session configuration the way every project CLI does: a
JSON5 file (``zenoh.Config.from_file``), then the connect / listen endpoints inserted
on top; explicit endpoints turn multicast scouting off.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

from protocol.errors import ProtocolError

__all__ = [
    "DataHandler",
    "LivelinessHandler",
    "Subscription",
    "Token",
    "Bus",
    "BusError",
    "ZenohBus",
    "InMemoryNetwork",
    "InMemoryBus",
    "zenoh_config",
]

log = logging.getLogger(__name__)

DataHandler = Callable[[str, bytes], None]
LivelinessHandler = Callable[[str, bool], None]


class BusError(ProtocolError):
    """The bus cannot be configured or opened, or a key expression is invalid."""


class Subscription(Protocol):
    def undeclare(self) -> None: ...


class Token(Protocol):
    def undeclare(self) -> None: ...


class Bus(Protocol):
    """What the companion needs from a publish / subscribe transport."""

    def publish(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, keyexpr: str, handler: DataHandler) -> Subscription: ...

    def declare_token(self, key: str) -> Token: ...

    def subscribe_liveliness(
        self, keyexpr: str, handler: LivelinessHandler, *, history: bool = True
    ) -> Subscription: ...

    def close(self) -> None: ...


def _key_expr(text: str, what: str):
    import zenoh

    try:
        return zenoh.KeyExpr(text)
    except zenoh.ZError as exc:
        raise BusError(what, f"invalid key expression {text!r}: {exc}") from None


def _concrete_key(text: str, what: str):
    ke = _key_expr(text, what)
    if any(c in text for c in "*$"):
        raise BusError(what, f"{text!r} is a pattern; a concrete key is needed here")
    return ke


# -- Zenoh ----------------------------------------------------------------------------


def zenoh_config(
    config_file: Path | str | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
):
    """A ``zenoh.Config``: the JSON5 file (if any), then the endpoints on top.

    Raises `BusError` naming the flag (``--zenoh-config``, ``--zenoh-connect``,
    ``--zenoh-listen``) that Zenoh rejected.
    """
    import zenoh

    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise BusError("--zenoh-config", f"file not found: {path}")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own ZError for a malformed file
            raise BusError("--zenoh-config", f"cannot load {path}: {exc}") from None
    else:
        conf = zenoh.Config()
    for flag, key, endpoints in (("--zenoh-connect", "connect/endpoints", connect),
                                 ("--zenoh-listen", "listen/endpoints", listen)):
        if not endpoints:
            continue
        try:
            conf.insert_json5(key, json.dumps(list(endpoints)))
        except Exception as exc:
            raise BusError(flag, f"rejected by Zenoh: {exc}") from None
    if connect or listen:
        # Explicit endpoints: do not also join whatever answers on multicast.
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class ZenohBus:
    """`Bus` over one zenoh-python 1.x session (opened here, closed by `close`)."""

    def __init__(self, config) -> None:
        import zenoh

        self._zenoh = zenoh
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise BusError("zenoh", f"cannot open a session: {exc}") from None
        self._publishers: dict[str, object] = {}
        self._entities: list = []  # subscribers and tokens, undeclared on close
        self._lock = threading.Lock()
        self._closed = False

    @property
    def session(self):
        return self._session

    def zid(self) -> str:
        return str(self._session.zid())

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            _concrete_key(key, "publish key")
            pub = self._session.declare_publisher(key)
            self._publishers[key] = pub
        pub.put(payload)

    def subscribe(self, keyexpr: str, handler: DataHandler) -> Subscription:
        _key_expr(keyexpr, "subscribe key expression")

        def on_sample(sample) -> None:
            handler(str(sample.key_expr), sample.payload.to_bytes())

        sub = self._session.declare_subscriber(keyexpr, on_sample)
        with self._lock:
            self._entities.append(sub)
        return sub

    def declare_token(self, key: str) -> Token:
        _concrete_key(key, "liveliness token key")
        token = self._session.liveliness().declare_token(key)
        with self._lock:
            self._entities.append(token)
        return token

    def subscribe_liveliness(
        self, keyexpr: str, handler: LivelinessHandler, *, history: bool = True
    ) -> Subscription:
        _key_expr(keyexpr, "liveliness key expression")
        put = self._zenoh.SampleKind.PUT

        def on_sample(sample) -> None:
            handler(str(sample.key_expr), sample.kind == put)

        sub = self._session.liveliness().declare_subscriber(keyexpr, on_sample,
                                                            history=history)
        with self._lock:
            self._entities.append(sub)
        return sub

    def close(self) -> None:
        """Withdraw the tokens first (peers see the delete), then close the session."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities, self._entities = self._entities, []
        for entity in reversed(entities):
            try:
                entity.undeclare()
            except self._zenoh.ZError as exc:
                log.debug("undeclare failed: %s", exc)
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except self._zenoh.ZError as exc:
                log.debug("undeclare failed: %s", exc)
        self._publishers = {}
        self._session.close()


# -- in memory ------------------------------------------------------------------------


class _MemEntity:
    def __init__(self, undeclare: Callable[[], None]) -> None:
        self._undeclare = undeclare
        self._done = False

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            self._undeclare()


class InMemoryNetwork:
    """The shared medium of several `InMemoryBus` objects (one per simulated process).

    Delivery is synchronous: ``publish`` calls every matching handler, on every bus of
    the network including the publisher's own (as Zenoh delivers local puts), before
    it returns. ``published`` records every (key, payload) for inspection.
    """

    def __init__(self) -> None:
        self._subs: list[tuple[object, object, DataHandler]] = []  # (bus, keyexpr, handler)
        self._live_subs: list[tuple[object, object, LivelinessHandler]] = []
        self._tokens: list[tuple[object, str]] = []  # (bus, key)
        self.published: list[tuple[str, bytes]] = []

    def bus(self) -> InMemoryBus:
        return InMemoryBus(self)

    def alive_keys(self) -> list[str]:
        return [key for _, key in self._tokens]

    def _publish(self, key: str, payload: bytes) -> None:
        self.published.append((key, payload))
        for _, ke, handler in list(self._subs):
            if ke.intersects(key):
                handler(key, payload)

    def _token_event(self, key: str, alive: bool) -> None:
        for _, ke, handler in list(self._live_subs):
            if ke.intersects(key):
                handler(key, alive)

    def _remove_bus(self, bus: object) -> None:
        self._subs = [s for s in self._subs if s[0] is not bus]
        self._live_subs = [s for s in self._live_subs if s[0] is not bus]
        gone = [key for owner, key in self._tokens if owner is bus]
        self._tokens = [t for t in self._tokens if t[0] is not bus]
        for key in gone:
            self._token_event(key, False)


class InMemoryBus:
    """`Bus` on an `InMemoryNetwork`; no threads, no sockets."""

    def __init__(self, network: InMemoryNetwork | None = None) -> None:
        self.network = network if network is not None else InMemoryNetwork()
        self.closed = False

    def _check_open(self) -> None:
        if self.closed:
            raise BusError("bus", "used after close()")

    def publish(self, key: str, payload: bytes) -> None:
        self._check_open()
        _concrete_key(key, "publish key")
        self.network._publish(key, bytes(payload))

    def subscribe(self, keyexpr: str, handler: DataHandler) -> Subscription:
        self._check_open()
        entry = (self, _key_expr(keyexpr, "subscribe key expression"), handler)
        self.network._subs.append(entry)
        return _MemEntity(lambda: self.network._subs.remove(entry)
                          if entry in self.network._subs else None)

    def declare_token(self, key: str) -> Token:
        self._check_open()
        _concrete_key(key, "liveliness token key")
        entry = (self, key)
        self.network._tokens.append(entry)
        self.network._token_event(key, True)

        def withdraw() -> None:
            if entry in self.network._tokens:
                self.network._tokens.remove(entry)
                self.network._token_event(key, False)

        return _MemEntity(withdraw)

    def subscribe_liveliness(
        self, keyexpr: str, handler: LivelinessHandler, *, history: bool = True
    ) -> Subscription:
        self._check_open()
        ke = _key_expr(keyexpr, "liveliness key expression")
        entry = (self, ke, handler)
        self.network._live_subs.append(entry)
        if history:
            for _, key in list(self.network._tokens):
                if ke.intersects(key):
                    handler(key, True)
        return _MemEntity(lambda: self.network._live_subs.remove(entry)
                          if entry in self.network._live_subs else None)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.network._remove_bus(self)
