"""What `relay-ground` publishes and when, with no clock and no network of its own.

Theory of operation. Simulated time t starts at 0. GPS epoch k falls at t = k / f_gps
and truth sample j at t = j / f_truth, both computed from the integer index, so the
schedule never drifts however late a tick runs. `GroundPublisher.publish_until(t)`
steps the traffic to each due epoch in time order and hands the payloads to a `Sink`:

    relay/v1/<fleet>/ground/<id>/gps     GroundFix  (seq per vehicle, +1 per fix sent)
    relay/v1/<fleet>/truth/ground/<id>   TruthSample (seq per vehicle, every sample)

``stamp_s = epoch_unix_s + t``: UNIX time when the run is in real time, the simulated
clock when it is sped up. A dropped fix sends nothing and uses no sequence number.

`Sink` is the one-method transport interface; `MemorySink` keeps what it is given, for
tests, and the Zenoh one lives in `sitl_sim.ground.cli`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from protocol import keys
from protocol.fields import check
from protocol.messages import encode
from protocol.scenario import Origin
from sitl_sim.ground.traffic import Traffic, ground_fixes, truth_samples

__all__ = ["Sink", "MemorySink", "PublishStats", "GroundPublisher"]

log = logging.getLogger(__name__)

_TIME_EPS_S = 1e-9


class Sink(Protocol):
    def put(self, key: str, payload: bytes) -> None: ...


@dataclass
class MemorySink:
    """A sink that records every (key, payload) it is given."""

    items: list[tuple[str, bytes]] = field(default_factory=list)

    def put(self, key: str, payload: bytes) -> None:
        self.items.append((key, payload))


@dataclass
class PublishStats:
    fixes: int = 0
    dropouts: int = 0
    outliers: int = 0
    truths: int = 0
    gps_epochs: int = 0
    truth_epochs: int = 0


class GroundPublisher:
    """Publishes the GPS fixes and the truth of a `Traffic` on schedule."""

    def __init__(self, traffic: Traffic, sink: Sink, origin: Origin, *,
                 fleet: str = keys.DEFAULT_FLEET, truth_rate_hz: float | None = None,
                 epoch_unix_s: float = 0.0) -> None:
        self.traffic = traffic
        self.sink = sink
        self.origin = origin
        self.gps_rate_hz = traffic.traffic.gps_rate_hz
        self.truth_rate_hz = self.gps_rate_hz if truth_rate_hz is None else truth_rate_hz
        check(math.isfinite(self.truth_rate_hz) and self.truth_rate_hz > 0, "truth_rate_hz",
              self.truth_rate_hz, "must be a finite number > 0")
        self.epoch_unix_s = float(epoch_unix_s)
        ids = traffic.ids
        all_keys = self.keys_for(ids, fleet)
        self.gps_keys, self.truth_keys = all_keys[:len(ids)], all_keys[len(ids):]
        self.gps_seq = np.zeros(len(ids), dtype=np.int64)
        self.truth_seq = np.zeros(len(ids), dtype=np.int64)
        self._k_gps = 0
        self._k_truth = 0
        self.stats = PublishStats()

    @staticmethod
    def keys_for(ids: list[str], fleet: str = keys.DEFAULT_FLEET) -> list[str]:
        """Every key a publisher for vehicles ``ids`` puts on: GPS keys, then truth keys."""
        return ([keys.ground_gps(fleet, gid) for gid in ids]
                + [keys.truth_ground(fleet, gid) for gid in ids])

    def next_gps_s(self) -> float:
        return self._k_gps / self.gps_rate_hz

    def next_truth_s(self) -> float:
        return self._k_truth / self.truth_rate_hz

    def next_event_s(self) -> float:
        """Simulated time of the next scheduled publication."""
        return min(self.next_gps_s(), self.next_truth_s())

    def publish_until(self, t_s: float) -> int:
        """Publish every epoch due at or before simulated time ``t_s``; returns the count."""
        sent = 0
        while self.next_event_s() <= t_s + _TIME_EPS_S:
            t = self.next_event_s()
            self.traffic.advance_to(t)
            stamp = self.epoch_unix_s + t
            truth = self.traffic.truth_enu_m()  # both epochs at t sample the same truth
            if abs(self.next_truth_s() - t) <= _TIME_EPS_S:
                sent += self._publish_truth(stamp, truth)
                self._k_truth += 1
            if abs(self.next_gps_s() - t) <= _TIME_EPS_S:
                sent += self._publish_gps(stamp, truth)
                self._k_gps += 1
        return sent

    def _publish_truth(self, stamp_s: float, truth_enu_m: np.ndarray) -> int:
        msgs = truth_samples(self.traffic.ids, truth_enu_m, self.truth_seq, stamp_s)
        for key, msg in zip(self.truth_keys, msgs, strict=True):
            self.sink.put(key, encode(msg))
        self.truth_seq += 1
        self.stats.truths += len(msgs)
        self.stats.truth_epochs += 1
        return len(msgs)

    def _publish_gps(self, stamp_s: float, truth_enu_m: np.ndarray) -> int:
        batch = self.traffic.gps(truth_enu_m)
        fixes = ground_fixes(self.traffic.ids, batch, self.origin,
                             self.traffic.traffic.gps_noise_m, self.gps_seq, stamp_s)
        sent = 0
        for k, (key, fix) in enumerate(zip(self.gps_keys, fixes, strict=True)):
            if fix is None:
                continue
            self.sink.put(key, encode(fix))
            self.gps_seq[k] += 1
            sent += 1
        self.stats.fixes += sent
        self.stats.dropouts += int((~batch.valid).sum())
        self.stats.outliers += int((batch.outlier & batch.valid).sum())
        self.stats.gps_epochs += 1
        return sent
