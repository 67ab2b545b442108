"""The publish / subscribe transport: a small interface and two implementations.

    Bus
    ├── ZenohBus      over an eclipse-zenoh 1.x session (the real network)
    └── InMemoryBus   buses of one InMemoryNetwork, in-process, for fast unit tests

Every Zenoh user of the project rides on it: the companion daemon, relay-ground's and
the bridges' sinks, the harness's truth follower. A bus publishes bytes on a key, calls
``handler(key, payload)`` for every sample on a subscribed key expression, declares
liveliness tokens and reports other tokens' appearance (``handler(key, True)``) and
withdrawal (``handler(key, False)``). With ``history=True`` a liveliness subscriber
first hears every token already alive; ``alive(keyexpr)`` asks which tokens are alive
now (a liveliness query: it returns as soon as the network has answered, at most
``timeout_s`` later). ``close()`` withdraws the bus's tokens (their subscribers see the
delete) and ends its subscriptions.

Handlers run on the transport's own threads (Zenoh's callback threads; the caller's
thread for the in-memory bus) and must never block: the handlers put the sample on a
queue and return (zenoh-python's callback rule). An exception escaping a handler is
caught, counted (``counters.handler_errors``) and logged at most once per
``LOG_INTERVAL_S``, with its traceback once per site (`protocol.links.logs`): one bad
sample never reaches the transport's threads.

Payload size. A sample longer than the bus's ``max_payload_bytes`` (default
`protocol.messages.MAX_PAYLOAD_BYTES`, the largest payload any v1 message may have) is
never copied out of the transport: the handler gets a `protocol.messages.Oversized`
record of its size instead of the bytes, so a flood of multi-megabyte samples cannot
fill the receiver's memory, and the receiver still counts and logs it as one bad input.

Key expressions follow Zenoh: ``*`` matches one chunk, ``**`` any number of chunks.
The in-memory bus matches with ``zenoh.KeyExpr.intersects`` itself, so both buses
route the same keys.

The session's configuration comes from `protocol.links.zenoh_config`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from protocol.errors import ProtocolError
from protocol.links.logs import LogLimiter
from protocol.messages import MAX_PAYLOAD_BYTES, Oversized

__all__ = [
    "DataHandler",
    "LivelinessHandler",
    "Subscription",
    "Token",
    "Bus",
    "BusError",
    "BusCounters",
    "Oversized",
    "LOG_INTERVAL_S",
    "ZenohBus",
    "InMemoryNetwork",
    "InMemoryBus",
]

log = logging.getLogger(__name__)

LOG_INTERVAL_S = 5.0  # at most one log line per kind of bus trouble per interval


DataHandler = Callable[[str, bytes | Oversized], None]
LivelinessHandler = Callable[[str, bool], None]


class BusError(ProtocolError):
    """The bus cannot be configured or opened, or a key expression is invalid."""


@dataclass
class BusCounters:
    oversized: int = 0  # samples over max_payload_bytes, handed on as `Oversized`
    handler_errors: int = 0  # exceptions that escaped a handler (caught by the bus)


def _check_limit(max_payload_bytes: int) -> int:
    if isinstance(max_payload_bytes, bool) or not isinstance(max_payload_bytes, int) \
            or max_payload_bytes < 1:
        raise BusError("max_payload_bytes", f"must be an integer >= 1, got "
                                            f"{max_payload_bytes!r}")
    return max_payload_bytes


class _Guard:
    """Counts and rate-limits the bus's own troubles; shared by both buses."""

    def __init__(self, max_payload_bytes: int, clock: Callable[[], float]) -> None:
        self.limit = _check_limit(max_payload_bytes)
        self.counters = BusCounters()
        self._lock = threading.Lock()
        self._log = LogLimiter(log, LOG_INTERVAL_S, clock=clock)

    def sized(self, size: int) -> bool:
        """Whether a sample of ``size`` bytes may be copied."""
        if size <= self.limit:
            return True
        with self._lock:
            self.counters.oversized += 1
        return False

    def call(self, handler: Callable, key: str, value: object) -> None:
        try:
            handler(key, value)
        except Exception:  # never let one sample's error reach the transport's threads
            with self._lock:
                self.counters.handler_errors += 1
                n = self.counters.handler_errors
            self._log.exception("handler", "bus handler failed on %.100s (%d so far)", key, n)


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

    def alive(self, keyexpr: str, timeout_s: float = 2.0) -> list[str]: ...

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


class ZenohBus:
    """`Bus` over one zenoh-python 1.x session (opened here, closed by `close`).

    ``max_payload_bytes``: larger samples reach the handler as `Oversized`, uncopied.
    """

    def __init__(self, config, *, max_payload_bytes: int = MAX_PAYLOAD_BYTES) -> None:
        import zenoh

        self._guard = _Guard(max_payload_bytes, time.monotonic)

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

    def _direct(self, callback):
        """``callback`` run on Zenoh's own receiving thread where zenoh-python allows it
        (``Callback(indirect=False)``, 1.10 on): no extra thread and queue in between.
        Under a flood of 64 KB samples that queue held some 20 MB; the handlers here
        only hand the sample to the inbox, so running them in place is cheap."""
        try:
            return self._zenoh.handlers.Callback(callback, indirect=False)
        except (AttributeError, TypeError):  # an older zenoh-python: a plain callback
            return callback

    @property
    def counters(self) -> BusCounters:
        return self._guard.counters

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
        guard = self._guard

        def on_sample(sample) -> None:
            payload = sample.payload
            size = len(payload)  # ZBytes knows its length without a copy
            value = payload.to_bytes() if guard.sized(size) else Oversized(size, guard.limit)
            guard.call(handler, str(sample.key_expr), value)

        sub = self._session.declare_subscriber(keyexpr, self._direct(on_sample))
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
        guard = self._guard

        def on_sample(sample) -> None:
            guard.call(handler, str(sample.key_expr), sample.kind == put)

        sub = self._session.liveliness().declare_subscriber(keyexpr, on_sample,
                                                            history=history)
        with self._lock:
            self._entities.append(sub)
        return sub

    def alive(self, keyexpr: str, timeout_s: float = 2.0) -> list[str]:
        """The keys of the liveliness tokens matching ``keyexpr`` alive now."""
        _key_expr(keyexpr, "liveliness key expression")
        replies = self._session.liveliness().get(keyexpr, timeout=timeout_s)
        return sorted({str(r.ok.key_expr) for r in replies if r.ok is not None})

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
    it returns. ``published`` records every (key, payload) for inspection. Each
    receiving bus applies its own ``max_payload_bytes`` and error guard, as a
    `ZenohBus` does.
    """

    def __init__(self) -> None:
        self._subs: list[tuple[object, object, DataHandler]] = []  # (bus, keyexpr, handler)
        self._live_subs: list[tuple[object, object, LivelinessHandler]] = []
        self._tokens: list[tuple[object, str]] = []  # (bus, key)
        self.published: list[tuple[str, bytes]] = []
        # key -> the subscriptions it matches, rebuilt when the subscriptions change: a
        # publish costs one dict lookup, not a key-expression match per subscriber.
        self._routes: dict[str, list[tuple[object, DataHandler]]] = {}

    def bus(self) -> InMemoryBus:
        return InMemoryBus(self)

    def alive_keys(self) -> list[str]:
        return [key for _, key in self._tokens]

    def _route(self, key: str) -> list[tuple[object, DataHandler]]:
        """The subscriptions ``key`` reaches (BusError for a key that is not concrete)."""
        route = self._routes.get(key)
        if route is None:
            _concrete_key(key, "publish key")
            route = [(bus, handler) for bus, ke, handler in self._subs if ke.intersects(key)]
            self._routes[key] = route
        return route

    def _set_subs(self, subs: list) -> None:
        self._subs = subs
        self._routes.clear()

    def _publish(self, key: str, payload: bytes) -> None:
        route = self._route(key)
        self.published.append((key, payload))
        for bus, handler in route:
            bus._deliver(handler, key, payload)

    def _token_event(self, key: str, alive: bool) -> None:
        for bus, ke, handler in list(self._live_subs):
            if ke.intersects(key):
                bus._guard.call(handler, key, alive)

    def _remove_bus(self, bus: object) -> None:
        self._set_subs([s for s in self._subs if s[0] is not bus])
        self._live_subs = [s for s in self._live_subs if s[0] is not bus]
        gone = [key for owner, key in self._tokens if owner is bus]
        self._tokens = [t for t in self._tokens if t[0] is not bus]
        for key in gone:
            self._token_event(key, False)


class InMemoryBus:
    """`Bus` on an `InMemoryNetwork`; no threads, no sockets."""

    def __init__(self, network: InMemoryNetwork | None = None, *,
                 max_payload_bytes: int = MAX_PAYLOAD_BYTES) -> None:
        self.network = network if network is not None else InMemoryNetwork()
        self.closed = False
        self._guard = _Guard(max_payload_bytes, time.monotonic)

    @property
    def counters(self) -> BusCounters:
        return self._guard.counters

    def _deliver(self, handler: DataHandler, key: str, payload: bytes) -> None:
        size = len(payload)
        value = payload if self._guard.sized(size) else Oversized(size, self._guard.limit)
        self._guard.call(handler, key, value)

    def _check_open(self) -> None:
        if self.closed:
            raise BusError("bus", "used after close()")

    def publish(self, key: str, payload: bytes) -> None:
        self._check_open()
        self.network._publish(key, bytes(payload))  # the key is checked once, when routed

    def subscribe(self, keyexpr: str, handler: DataHandler) -> Subscription:
        self._check_open()
        entry = (self, _key_expr(keyexpr, "subscribe key expression"), handler)
        net = self.network
        net._set_subs([*net._subs, entry])
        return _MemEntity(lambda: net._set_subs([s for s in net._subs if s is not entry]))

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
                    self._guard.call(handler, key, True)
        return _MemEntity(lambda: self.network._live_subs.remove(entry)
                          if entry in self.network._live_subs else None)

    def alive(self, keyexpr: str, timeout_s: float = 2.0) -> list[str]:
        self._check_open()
        ke = _key_expr(keyexpr, "liveliness key expression")
        return sorted({key for key in self.network.alive_keys() if ke.intersects(key)})

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.network._remove_bus(self)
