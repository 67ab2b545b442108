"""The mission scene's outputs: an MCAP file (``--mcap FILE``), a live view (``--live``).

Theory of operation. `SceneSink` owns the I/O of `sitl_sim.harness.foxglove_scene`: the
harness hands it one `MissionFrame` per control period (`SceneSink.submit`, from the
``on_period`` hook of `relay-sim run` or `relay-sim fast`) and a worker thread of its
own turns the frames into messages (`SceneBuilder`) and logs them on foxglove-sdk
channels. Each output has its own `foxglove.Context`, so the file holds exactly what the
mission produced and nothing a viewer asked for:

- the MCAP file (foxglove-sdk's writer, zstd chunks): the static scene once, at the
  mission's start, then every period's messages, each with the period's UNIX stamp as
  its log time; the mission's settings as an MCAP metadata record ``relay-mission``;
- the WebSocket server (foxglove-sdk's, protocol ``foxglove.sdk.v1``) on ``--live-host``
  (127.0.0.1, loopback only, unless told otherwise) and ``--live-port`` (8765): the same
  channels; the static scene again whenever a viewer subscribes to one of its topics,
  since a late viewer would never see it otherwise.

The control loop comes first. `submit` only puts a snapshot on a bounded queue; in
``relay-sim run`` a full queue drops its oldest frame (counted and logged at the end),
so neither the harness's recorder loop nor any companion (separate processes) waits
for a viewer; the WebSocket server drops what a slow client cannot take (its backlog).
``relay-sim fast`` has no clock to keep, so there `submit` waits for room: every period
reaches the file. With ``--live`` it is paced, ``--live-pace`` mission seconds per
second of wall time (1: real time), so a viewer can watch it.

`BusFeed` is the harness's view of the bus for the scene: the latest Plan of every UAV
and the latest GPS fix of every vehicle, kept raw by the bus's callbacks (a dict store,
never a decode) and decoded strictly when a frame is taken.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from protocol import keys
from protocol.errors import MessageError, ProtocolError
from protocol.links.cli import int_in
from sitl_sim.harness.foxglove_scene import (
    METRICS_SCHEMA,
    STATIC_TOPICS,
    MissionFrame,
    SceneBuilder,
    TrackView,
)

if TYPE_CHECKING:
    from protocol.buildings import City
    from protocol.scenario import Scenario

__all__ = ["DEFAULT_LIVE_PORT", "SceneSink", "BusFeed", "add_scene_arguments", "open_scene",
           "with_scene", "fast_frame", "run_frame", "track_view", "live_banner"]

log = logging.getLogger(__name__)

DEFAULT_LIVE_PORT = 8765  # Foxglove's usual WebSocket port
DEFAULT_LIVE_HOST = "127.0.0.1"
_QUEUE_FRAMES = 64  # 32 s of periods at T_s = 0.5 s
_STOP = object()
_JOIN_S = 30.0  # the longest wait at close for the frames still queued


class _Output:
    """One foxglove Context with its channels (created on first use) and its sink."""

    def __init__(self, name: str) -> None:
        import foxglove

        self.name = name
        self.context = foxglove.Context()
        self.channels: dict[str, Any] = {}
        self.sink: Any = None
        self.messages = 0

    def declare(self, topic: str, kind: str) -> None:
        """Create the channel of ``topic`` for messages of type ``kind`` ("json": JSON)."""
        import foxglove
        from foxglove import channels

        if topic in self.channels:
            return
        if kind == "json":
            ch = foxglove.Channel(topic, schema=METRICS_SCHEMA, context=self.context)
        else:
            ch = getattr(channels, f"{kind}Channel")(topic, context=self.context)
        self.channels[topic] = ch

    def log(self, topic: str, msg: Any, log_time_ns: int) -> None:
        if topic not in self.channels:
            self.declare(topic, "json" if isinstance(msg, dict) else type(msg).__name__)
        self.channels[topic].log(msg, log_time=log_time_ns)
        self.messages += 1


def _listener(on_static_subscribe: Callable[[], None]):
    from foxglove.websocket import ServerListener

    class _Listener(ServerListener):
        def on_subscribe(self, client, channel) -> None:  # noqa: ARG002 - the SDK's signature
            if channel.topic in STATIC_TOPICS:
                on_static_subscribe()

    return _Listener()


class SceneSink:
    """The scene's outputs and the worker thread that feeds them (module docstring)."""

    def __init__(self, scenario: Scenario, city: City, *, mcap_path: Path | None = None,
                 live: tuple[str, int] | None = None, drop_when_full: bool = True,
                 start_stamp_s: float | None = None, metadata: Mapping[str, str] | None = None,
                 queue_frames: int = _QUEUE_FRAMES, tracks: bool = False) -> None:
        if mcap_path is None and live is None:
            raise ValueError("SceneSink: needs an MCAP path, a live endpoint, or both")
        if queue_frames < 1:
            raise ValueError(f"queue_frames: must be >= 1, got {queue_frames!r}")
        self.builder = SceneBuilder(scenario, city)
        self.mcap_path = None if mcap_path is None else Path(mcap_path)
        self.live = live
        self.tracks = tracks  # whether frames carry the companions' tracks (fast time)
        self.drop_when_full = drop_when_full
        # The static scene's stamp: given (fast time's epoch), or the first period's, the
        # file then starting with the mission (a live viewer gets it at once, stamped now).
        self._static_in_file = start_stamp_s is not None
        self.start_stamp_s = time.time() if start_stamp_s is None else float(start_stamp_s)
        self.metadata = dict(metadata or {})
        self._queue: queue.Queue = queue.Queue(maxsize=queue_frames)
        self._resend = threading.Event()
        self._outputs: list[_Output] = []
        self._file: _Output | None = None
        self._view: _Output | None = None
        self._worker: threading.Thread | None = None
        self._static: list = []
        self._last_stamp_s = self.start_stamp_s
        self.server = None
        self.frames_submitted = 0
        self.frames_written = 0
        self.frames_dropped = 0
        self.errors = 0

    # -- lifecycle ---------------------------------------------------------------------
    def open(self) -> SceneSink:
        """Open the file and start the server (a bad path or port is a `ProtocolError`),
        then the worker, which logs the static scene first."""
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        try:
            if self.mcap_path is not None:
                self._file = _Output("mcap")
                try:
                    # zstd on the writing thread: no compression threads of its own to
                    # compete with the companions for the cores.
                    self._file.sink = foxglove.open_mcap(
                        self.mcap_path, allow_overwrite=True, context=self._file.context,
                        writer_options=MCAPWriteOptions(compression_threads=0))
                except OSError as exc:
                    raise ProtocolError("--mcap", f"cannot write {self.mcap_path}: "
                                                  f"{exc.strerror or exc}") from None
                if self.metadata:
                    self._file.sink.write_metadata("relay-mission", self.metadata)
                self._outputs.append(self._file)
            if self.live is not None:
                host, port = self.live
                self._view = _Output("live")
                try:
                    self.server = foxglove.start_server(
                        name="relay-sim", host=host, port=port, context=self._view.context,
                        server_listener=_listener(self._resend.set))
                except RuntimeError as exc:
                    why = str(exc).removeprefix("FoxgloveError: ")
                    flag = "--live-port" if "in use" in why or "ermission" in why else \
                        "--live-host"
                    raise ProtocolError(flag, f"cannot serve on {host}:{port}: {why}") from None
                self._view.sink = self.server
                self._outputs.append(self._view)
                # A listening port is worth a line at every verbosity: WARNING.
                log.warning("%s", live_banner(host, self.server.port))
            # Every channel now, before any viewer connects: a viewer that subscribes as
            # soon as a channel is advertised would otherwise race its registration.
            for out in self._outputs:
                for topic, kind in self.builder.channels(tracks=self.tracks):
                    out.declare(topic, kind)
        except BaseException:
            self._close_outputs()
            raise
        self._worker = threading.Thread(target=self._work, name="scene", daemon=True)
        self._worker.start()
        return self

    def submit(self, frame: MissionFrame) -> None:
        """Queue one period's frame: drop the oldest when full (run) or wait (fast)."""
        self.frames_submitted += 1
        if not self.drop_when_full:
            self._queue.put(frame)
            return
        while True:
            try:
                self._queue.put_nowait(frame)
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                    self.frames_dropped += 1
                except queue.Empty:
                    pass

    def close(self) -> dict[str, Any]:
        """Write what is queued, close the file and stop the server; the counts."""
        if self._worker is not None:
            self._queue.put(_STOP)
            self._worker.join(timeout=None if not self.drop_when_full else _JOIN_S)
            if self._worker.is_alive():
                log.warning("scene: the writer did not finish in %.0f s", _JOIN_S)
            self._worker = None
        self._close_outputs()
        stats = self.stats()
        if self.mcap_path is not None:
            log.info("scene: %d periods written to %s (%d dropped)", self.frames_written,
                     self.mcap_path, self.frames_dropped)
        if self.frames_dropped or self.errors:
            log.warning("scene: %d periods dropped, %d errors", self.frames_dropped,
                        self.errors)
        return stats

    def stats(self) -> dict[str, Any]:
        return {"frames_submitted": self.frames_submitted, "frames_written": self.frames_written,
                "frames_dropped": self.frames_dropped, "errors": self.errors,
                "messages": {o.name: o.messages for o in self._outputs}}

    def _close_outputs(self) -> None:
        if self._file is not None and self._file.sink is not None:
            self._file.sink.close()
            self._file.sink = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    # -- the worker --------------------------------------------------------------------
    def _work(self) -> None:
        self._guarded(self._write_static)
        while True:
            try:
                item = self._queue.get(timeout=0.2)
            except queue.Empty:
                item = None
            if self._resend.is_set():
                self._resend.clear()
                if self._view is not None:
                    stamp = int(self._last_stamp_s * 1e9)
                    self._guarded(lambda s=stamp: [self._view.log(t, m, s)
                                                   for t, m in self._static])
            if item is _STOP:
                return
            if item is not None:
                self._guarded(lambda f=item: self._write_frame(f))

    def _guarded(self, fn: Callable[[], object]) -> None:
        try:
            fn()
        except Exception:  # a scene bug must not stop the mission: count it, log it once
            self.errors += 1
            if self.errors == 1:
                log.exception("scene: cannot write a message (further errors only counted)")

    def _write_static(self) -> None:
        self._static = self.builder.static_messages(self.start_stamp_s)
        stamp = int(self.start_stamp_s * 1e9)
        for out in self._outputs:
            if out is self._view or self._static_in_file:
                for topic, msg in self._static:
                    out.log(topic, msg, stamp)

    def _write_frame(self, frame: MissionFrame) -> None:
        stamp = int(frame.stamp_s * 1e9)
        if not self._static_in_file and self._file is not None:
            self._static_in_file = True
            for topic, msg in self._static:
                self._file.log(topic, msg, stamp)
        msgs = self.builder.frame_messages(frame)
        self._last_stamp_s = frame.stamp_s
        for out in self._outputs:
            for topic, msg in msgs:
                out.log(topic, msg, stamp)
        self.frames_written += 1

    # -- the harness's hooks -------------------------------------------------------------
    def fast_hook(self, pace: float | None = None) -> Callable:
        """``on_period(world, record)`` of `run_fast`: a frame per period, and with
        ``pace`` mission seconds per wall second, the mission held to that pace."""
        state: dict[str, Any] = {}

        def on_period(world, rec) -> None:
            feed = state.get("feed")
            if feed is None:
                feed = state["feed"] = BusFeed(world.bus, world.fleet_name,
                                               world.scenario.origin)
                state["wall0"] = time.monotonic() - rec.t_s / pace if pace else 0.0
            self.submit(fast_frame(world, rec, feed))
            if pace:
                ahead = state["wall0"] + world.t_s / pace - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
        return on_period

    def run_hook(self) -> Callable:
        """``on_period(mission, record)`` of `LiveMission`: a frame per recorded period."""
        state: dict[str, Any] = {}

        def on_period(mission, rec) -> None:
            feed = state.get("feed")
            if feed is None:
                feed = state["feed"] = BusFeed(mission.bus, mission.config.fleet,
                                               mission.scenario.origin, plans=False)
            self.submit(run_frame(mission, rec, feed))
        return on_period


def live_banner(host: str, port: int) -> str:
    """The log line that says where the live view is served, and to whom."""
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    reach = ("loopback only; --live-host 0.0.0.0 serves other machines" if loopback
             else f"bound to {host}: reachable from other machines")
    return (f"live view on ws://{host}:{port} ({reach}); in Foxglove: Open connection > "
            f"Foxglove WebSocket")


class BusFeed:
    """The latest Plan of every UAV and GPS fix of every vehicle, from a harness bus."""

    def __init__(self, bus, fleet: str, origin, *, plans: bool = True) -> None:
        self.origin = origin
        self._plans: dict[str, object] = {}
        self._fixes: dict[str, object] = {}
        self._decoded: dict[str, tuple[object, object]] = {}  # key -> (payload, message)
        self.invalid = 0
        self._subs = [bus.subscribe(keys.ground_gps_all(fleet), self._fixes.__setitem__)]
        if plans:
            self._subs.append(bus.subscribe(keys.uav_plan_all(fleet), self._plans.__setitem__))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs = []

    def _latest(self, raw: dict, cls) -> list:
        from protocol.messages import decode_as

        out = []
        for key, payload in dict(raw).items():  # a copy: the bus's thread may add keys
            seen = self._decoded.get(key)
            if seen is not None and seen[0] is payload:
                out.append(seen[1])
                continue
            try:
                msg = decode_as(cls, payload)
            except (MessageError, TypeError):
                self.invalid += 1
                continue
            self._decoded[key] = (payload, msg)
            out.append(msg)
        return out

    def plans(self) -> dict[int, object]:
        from protocol.messages import Plan

        return {p.uav_id: p for p in self._latest(self._plans, Plan)}

    def fixes_m(self) -> dict[str, tuple[float, float, float]]:
        from protocol.geodesy import enu_point
        from protocol.messages import GroundFix

        out = {}
        for fix in self._latest(self._fixes, GroundFix):
            p = enu_point(fix.lat_deg, fix.lon_deg, fix.alt_m, self.origin)
            if p is not None:
                out[fix.id] = p
        return out


def track_view(tracker, stamp_s: float) -> TrackView:
    """A companion tracker's estimate of every vehicle at ``stamp_s`` (filters unchanged)."""
    if len(tracker) == 0:
        return TrackView((), np.zeros((0, 3)), np.zeros((0, 2)))
    pred = tracker.predict([stamp_s])
    pos = np.column_stack([pred.pos_enu_m[:, 0, :], pred.alt_m])
    sigma = np.sqrt(np.maximum(np.diagonal(pred.cov_m2[:, 0], axis1=1, axis2=2), 0.0))
    return TrackView(tuple(pred.vehicle_ids), pos, sigma)


def fast_frame(world, rec, feed: BusFeed) -> MissionFrame:
    """The frame of a fast-time period just stepped: the record, each companion's
    tracks, the heading along the chord the UAV flew over the period."""
    stamp = world.epoch_s + rec.t_s
    heading = {}
    for k, u in enumerate(world.uavs):
        d = np.asarray(u.autopilot.state.pos_enu_m) - rec.uav_pos_m[k]
        if math.hypot(d[0], d[1]) > 1e-6:
            heading[u.id] = math.atan2(d[1], d[0])
    return MissionFrame(
        t_s=rec.t_s, stamp_s=stamp, uav_ids=tuple(u.id for u in world.uavs),
        uav_pos_m=rec.uav_pos_m, ground_ids=tuple(world.ground_ids),
        ground_pos_m=rec.ground_pos_m, with_uavs=rec.with_uavs, ground_only=rec.ground_only,
        network=world.recorder.last_network, uav_heading_rad=heading, plans=feed.plans(),
        tracks={u.id: track_view(u.core.tracker, stamp) for u in world.uavs},
        fixes_m=feed.fixes_m())


def run_frame(mission, rec, feed: BusFeed) -> MissionFrame:
    """The frame of a real-time period just recorded: the record, the plans the recorder
    saw, the headings of the latest telemetry (the companions' tracks stay in their
    processes)."""
    sc = mission.scenario
    heading = {}
    for u in sc.uavs:
        h = mission.aircraft.telemetry(u.id).heading_rad
        if h is not None:
            heading[u.id] = float(h)
    return MissionFrame(
        t_s=rec.t_s, stamp_s=mission.epoch0_unix_s + rec.t_s,
        uav_ids=tuple(u.id for u in sc.uavs), uav_pos_m=rec.uav_pos_m,
        ground_ids=tuple(g.id for g in sc.ground), ground_pos_m=rec.ground_pos_m,
        with_uavs=rec.with_uavs, ground_only=rec.ground_only,
        network=mission.recorder.last_network, uav_heading_rad=heading,
        plans=dict(mission.truth.last_plan), fixes_m=feed.fixes_m())


def _pace(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return x


def add_scene_arguments(p: argparse.ArgumentParser, *, pace: bool = False) -> None:
    """--mcap FILE, --live, --live-port, --live-host (and, in fast time, --live-pace)."""
    g = p.add_argument_group("scene for Foxglove (docs/FOXGLOVE.md)")
    g.add_argument("--mcap", type=Path, default=None, metavar="FILE",
                   help="write the mission as a Foxglove scene to this MCAP file: buildings, "
                        "airspace, vehicles, plans, tracks, spanning tree, metrics, map fixes")
    g.add_argument("--live", action="store_true",
                   help="stream the same scene live over Foxglove's WebSocket server")
    g.add_argument("--live-port", type=int_in(0, 65535, "0 picks a free port"),
                   default=DEFAULT_LIVE_PORT, metavar="PORT",
                   help=f"port of the live server (default {DEFAULT_LIVE_PORT}; 0 picks a free "
                        "one, logged)")
    g.add_argument("--live-host", default=DEFAULT_LIVE_HOST, metavar="HOST",
                   help=f"address the live server binds to (default {DEFAULT_LIVE_HOST}: this "
                        "machine only)")
    if pace:
        g.add_argument("--live-pace", type=_pace, default=1.0, metavar="X",
                       help="with --live, fly X mission seconds per second of wall time "
                            "(default 1: real time)")


def open_scene(args: argparse.Namespace, scenario: Scenario, *, mode: str,
               start_stamp_s: float | None = None) -> SceneSink | None:
    """The `SceneSink` the flags ask for (None without --mcap and --live), opened."""
    from protocol.buildings import load_city

    if args.mcap is None and not args.live:
        return None
    path = args.mcap
    if path is not None:
        if path.is_dir():
            raise ProtocolError("--mcap", f"{path} is a directory; give a file name")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ProtocolError("--mcap", f"cannot create {path.parent}: "
                                          f"{exc.strerror or exc}") from None
    meta = {"mode": mode, "scenario": str(scenario.source), "seed": str(args.seed),
            "planner": args.planner, "autopilot": args.autopilot,
            "duration_s": f"{args.duration:g}", "origin": f"{scenario.origin.lat_deg:.8f},"
            f"{scenario.origin.lon_deg:.8f},{scenario.origin.alt_m:g}"}
    sink = SceneSink(scenario, load_city(scenario), mcap_path=path,
                     live=(args.live_host, args.live_port) if args.live else None,
                     drop_when_full=(mode == "run"), start_stamp_s=start_stamp_s,
                     metadata=meta, tracks=(mode == "fast"))
    return sink.open()


def with_scene(args: argparse.Namespace, mode: str, fly: Callable[[Callable | None], Any],
               scenario: Scenario | None = None) -> Any:
    """``fly(on_period)`` with the scene the flags ask for (``on_period`` None without
    --mcap and --live), closed when the mission ends, however it ends. ``mode`` is
    "run" or "fast" (`SceneSink.run_hook`, `SceneSink.fast_hook`)."""
    if args.mcap is None and not args.live:
        return fly(None)
    if scenario is None:
        from protocol.scenario import load_scenario

        scenario = load_scenario(args.scenario)
    stamp = None
    if mode == "fast":
        from sitl_sim.harness.fast_time import FAST_EPOCH_UNIX_S

        stamp = FAST_EPOCH_UNIX_S
    scene = open_scene(args, scenario, mode=mode, start_stamp_s=stamp)
    hook = scene.run_hook() if mode == "run" else scene.fast_hook(
        args.live_pace if args.live else None)
    try:
        return fly(hook)
    finally:
        scene.close()
