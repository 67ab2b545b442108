"""The companion's input edge: bounded per-key queues between the bus and the control loop.

The bus's callbacks (Zenoh's threads) only `Inbox.put` a sample and return; the control
loop `pop`s samples within its own budget of time and count per control period
(`companion.daemon.service`). Surplus is shed here, before anything is decoded, and
shed per key, so that one flooding key cannot starve the others:

* **Per key, the newest samples.** A key (one vehicle's fixes, one peer's plans, one
  liveliness token; one queue per lane and key) holds at most ``depth`` samples and
  ``key_bytes`` bytes. A sample beyond ``depth`` pushes out the same key's oldest one
  (shed ``superseded``): the newest fix of a vehicle and the newest plan of a peer are
  what matter, an older one is stale. Beyond ``key_bytes`` the key's largest sample goes
  first, the oldest of equal ones (shed ``bytes``): a genuine fix (under 300 bytes)
  outlives the large samples of a flood on its own key. Order within a key is kept, so
  the core's sequence guard sees a sender's samples in the order they came.
* **Two classes of key.** ``known`` keys (the scenario's vehicles and UAVs) always
  have a place; at most ``max_keys`` other keys are held at once, and a sample of a
  new other key beyond that is refused (shed ``keys``). A flood of made-up keys
  therefore fills only the other class.
* **Fair service.** `pop` serves the keys in turn, one sample each, the known class
  before the other: every legitimate vehicle's newest fix reaches the tracker in every
  pass, however many samples wait on other keys.

Why not Zenoh's own `RingChannel` handler: it keeps the newest N samples of a
subscriber, not of a key, so one flooding key would push every other key's samples out
of the ring, and what it drops it drops uncounted. The bus runs the callback on Zenoh's
receiving thread (`protocol.links.bus`), which costs a few microseconds a sample.

Memory: at most (``max_keys`` + number of known keys) x ``key_bytes`` bytes of
samples, whatever the input rate (each sample is charged its length plus
``ENTRY_BYTES`` of bookkeeping). Counters: ``shed_<lane>_<class>_<reason>``, e.g.
``shed_fix_other_keys``, where the lane is the caller's kind of input (``fix``,
``plan``, ``alive``) and the class ``known`` or ``other``.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

__all__ = ["ENTRY_BYTES", "InboxLimits", "Inbox"]

ENTRY_BYTES = 128  # bookkeeping charged per held sample (tuple, deque slot, key)
KNOWN, OTHER = "known", "other"


@dataclass(frozen=True)
class InboxLimits:
    """Bounds of the input edge (module docstring)."""

    depth: int = 64  # samples held per key; bursts of a sender fit
    key_bytes: int = 128 * 1024  # bytes held per key: two of the largest v1 payloads
    max_keys: int = 128  # keys outside the known set held at once

    def __post_init__(self) -> None:
        for name in ("depth", "key_bytes", "max_keys"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {value!r}")


@dataclass
class _Queue:
    lane: str
    cls: str
    items: deque = field(default_factory=deque)  # (value, received_s, charge)
    bytes: int = 0


def _charge(value: object) -> int:
    if isinstance(value, bytes | bytearray | memoryview):
        return len(value) + ENTRY_BYTES
    return ENTRY_BYTES


class Inbox:
    """Per-key bounded queues, served in turn (module docstring); thread-safe."""

    def __init__(self, known: Iterable[str] = (), limits: InboxLimits | None = None, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.limits = limits if limits is not None else InboxLimits()
        self.known = frozenset(known)
        self._clock = clock
        self._lock = threading.Lock()
        self._pending = {KNOWN: OrderedDict(), OTHER: OrderedDict()}  # key -> _Queue
        self._bytes = 0
        self._count = 0
        self._shed: dict[str, int] = {}
        self.peak_bytes = 0

    @property
    def bound_bytes(self) -> int:
        """The most bytes the held samples can ever be charged."""
        return (self.limits.max_keys + len(self.known)) * self.limits.key_bytes

    def __len__(self) -> int:
        return self._count

    @property
    def bytes(self) -> int:
        return self._bytes

    def _shed_one(self, q: _Queue, reason: str, n: int = 1) -> None:
        name = f"shed_{q.lane}_{q.cls}_{reason}"
        self._shed[name] = self._shed.get(name, 0) + n

    def put(self, lane: str, key: str, value: object) -> None:
        """Hold one sample of ``key`` (from any thread; never blocks for long)."""
        charge = _charge(value)
        lim = self.limits
        with self._lock:
            now = self._clock()
            cls = KNOWN if key in self.known else OTHER
            table = self._pending[cls]
            # One queue per lane and key: a put on a wildcard key reaches several
            # subscribers (plans and states), each of which must see it as its own.
            q = table.get((lane, key))
            if q is None:
                if cls == OTHER and len(table) >= lim.max_keys:
                    name = f"shed_{lane}_{cls}_keys"
                    self._shed[name] = self._shed.get(name, 0) + 1
                    return
                q = table[(lane, key)] = _Queue(lane, cls)
            q.items.append((value, now, charge))
            q.bytes += charge
            self._bytes += charge
            self._count += 1
            while len(q.items) > lim.depth:
                self._drop_oldest(q, "superseded")
            while q.bytes > lim.key_bytes and len(q.items) > 1:
                self._drop_largest(q)
            if self._bytes > self.peak_bytes:
                self.peak_bytes = self._bytes

    def _drop_oldest(self, q: _Queue, reason: str) -> None:
        _, _, charge = q.items.popleft()
        q.bytes -= charge
        self._bytes -= charge
        self._count -= 1
        self._shed_one(q, reason)

    def _drop_largest(self, q: _Queue) -> None:
        items = q.items
        i = max(range(len(items)), key=lambda j: (items[j][2], -j))  # the oldest largest
        _, _, charge = items[i]
        del items[i]
        q.bytes -= charge
        self._bytes -= charge
        self._count -= 1
        self._shed_one(q, "bytes")

    def pop(self) -> tuple[str, str, object, float] | None:
        """The next sample to handle, (lane, key, value, received_s), None if none:
        the oldest sample of the key whose turn it is, known keys first."""
        with self._lock:
            for cls in (KNOWN, OTHER):
                table = self._pending[cls]
                if not table:
                    continue
                slot, q = next(iter(table.items()))
                value, received_s, charge = q.items.popleft()
                q.bytes -= charge
                self._bytes -= charge
                self._count -= 1
                if q.items:
                    table.move_to_end(slot)  # its next sample waits for the others' turn
                else:
                    del table[slot]
                return q.lane, slot[1], value, received_s
        return None

    def shed(self) -> dict[str, int]:
        """Samples shed so far, by ``shed_<lane>_<class>_<reason>``."""
        with self._lock:
            return dict(self._shed)
