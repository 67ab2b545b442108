"""What a relay-companion's log says about its peers, for the mission summary and tests.

Theory of operation. relay-companion logs with ``%(asctime)s %(levelname)s %(name)s:
%(message)s`` (local time, millisecond resolution), and its core logs one line per
peer event:

    peer UAV <id>: first plan (seq <n>)          the first plan planned around
    peer UAV <id> is back: plan seq <n>          a dropped peer's plans resumed
    peer UAV <id> withdrew its token: dropped    liveliness token deleted
    peer UAV <id> dropped: no plan for <x> s     plan timeout

and one line per control tick ending in ``tracks <m>, peers <k>, link <state>``.
`parse_companion_log` turns a log into a `CompanionLog`: the UNIX time of every peer
event and the number of peers of each tick, so a test can check that every companion
saw both its peers and when it dropped a killed one.
"""

from __future__ import annotations

import datetime as _dt
import re
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["PeerEvent", "CompanionLog", "parse_companion_log", "counters_of"]

_STAMP = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) ")
_PEER = re.compile(r"peer UAV (\d+)(: first plan| is back| withdrew its token| dropped)")
_TICK = re.compile(r"tick (\d+): u=.*\btracks (\S+), peers (\S+), link (\w+)")
_KINDS = {": first plan": "first_plan", " is back": "back", " withdrew its token": "withdrawn",
          " dropped": "timeout"}


@dataclass(frozen=True)
class PeerEvent:
    unix_s: float
    uav_id: int
    kind: str  # first_plan | back | withdrawn | timeout


@dataclass
class CompanionLog:
    peer_events: list[PeerEvent] = field(default_factory=list)
    tick_peers: list[tuple[float, int]] = field(default_factory=list)  # (UNIX, peers)
    ticks_commanded: int = 0

    def peers_seen(self) -> list[int]:
        """Peers whose plans this companion used at least once."""
        return sorted({e.uav_id for e in self.peer_events if e.kind in ("first_plan", "back")})

    def first_drop_after(self, uav_id: int, unix_s: float) -> PeerEvent | None:
        """The first drop of ``uav_id`` (withdrawn or timeout) at or after ``unix_s``."""
        for e in self.peer_events:
            if e.uav_id == uav_id and e.kind in ("withdrawn", "timeout") and e.unix_s >= unix_s:
                return e
        return None

    @property
    def max_peers(self) -> int:
        return max((p for _, p in self.tick_peers), default=0)


def _unix(stamp: str) -> float:
    """UNIX seconds of a logging ``asctime`` (local time)."""
    return _dt.datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()


def parse_companion_log(path: Path | str) -> CompanionLog:
    """The peer events and per-tick peer counts of one companion log (empty if missing)."""
    out = CompanionLog()
    p = Path(path)
    if not p.exists():
        return out
    for line in p.read_text(encoding="utf-8", errors="replace").splitlines():
        m = _STAMP.match(line)
        if m is None:
            continue
        t = _unix(m.group(1))
        pm = _PEER.search(line)
        if pm is not None:
            out.peer_events.append(PeerEvent(t, int(pm.group(1)), _KINDS[pm.group(2)]))
            continue
        tm = _TICK.search(line)
        if tm is not None:
            out.ticks_commanded += 1
            if tm.group(3).isdigit():
                out.tick_peers.append((t, int(tm.group(3))))
    return out


def counters_of(path: Path | str) -> dict[str, int]:
    """The last ``counters:`` line of a companion log as a dict ({} if there is none)."""
    p = Path(path)
    if not p.exists():
        return {}
    lines = [line for line in p.read_text(encoding="utf-8", errors="replace").splitlines()
             if " counters: " in line]
    if not lines:
        return {}
    return {k: int(v) for k, v in re.findall(r"(\w+) (\d+)", lines[-1].split(" counters: ", 1)[1])}
