"""Reading a mission scene back: from its MCAP file (the `mcap` reader) or from the live
Foxglove WebSocket server (a `websockets` client speaking ``foxglove.sdk.v1``).

Protobuf messages are decoded with the FileDescriptorSet the channel carries
(`mcap_protobuf`), JSON ones with `json`; nothing here knows the writer's code.
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

__all__ = ["Scene", "read_mcap", "decode_foxglove", "LiveCapture", "capture_live",
           "watch"]


@dataclass
class Scene:
    """Messages by topic: [(log time ns, decoded message)], and the schema names."""

    messages: dict[str, list] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)
    metadata: dict[str, dict] = field(default_factory=dict)

    def count(self, topic: str) -> int:
        return len(self.messages.get(topic, []))

    def latest(self, topic: str):
        return self.messages[topic][-1][1]


class _Decoder:
    def __init__(self) -> None:
        self._factory = DecoderFactory()
        self._cache: dict = {}

    def __call__(self, encoding: str, schema: Schema | None, data: bytes):
        if encoding == "json":
            return json.loads(data)
        key = (schema.name, schema.data)
        dec = self._cache.get(key)
        if dec is None:
            dec = self._cache[key] = self._factory.decoder_for(encoding, schema)
        return dec(data)


def decode_foxglove(msg):
    """A foxglove-sdk message as a reader sees it: encoded, then decoded from its schema."""
    schema = type(msg).get_schema()
    return _Decoder()(schema.encoding, Schema(0, schema.data, schema.encoding, schema.name),
                      msg.encode())


def read_mcap(path: Path | str) -> Scene:
    scene = Scene()
    decode = _Decoder()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            scene.schemas[channel.topic] = schema.name
            scene.messages.setdefault(channel.topic, []).append(
                (msg.log_time, decode(channel.message_encoding, schema, msg.data)))
        for m in reader.iter_metadata():
            scene.metadata[m.name] = dict(m.metadata)
    return scene


@dataclass
class LiveCapture(Scene):
    """A live capture: also the wall time each message arrived (time.monotonic)."""

    arrivals: dict[str, list[float]] = field(default_factory=dict)
    subprotocol: str = ""


async def _capture(url: str, until_s: float, connect_s: float) -> LiveCapture:
    import websockets

    out = LiveCapture()
    decode = _Decoder()
    deadline = time.monotonic() + connect_s
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"],
                                          max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    channels: dict[int, dict] = {}
    async with ws:
        out.subprotocol = ws.subprotocol
        end = time.monotonic() + until_s
        next_sub = 1
        while (left := end - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=left)
            except TimeoutError:
                break
            except websockets.ConnectionClosed:
                break
            if isinstance(raw, str):
                op = json.loads(raw)
                if op.get("op") == "advertise":
                    subs = []
                    for ch in op["channels"]:
                        enc = ch.get("schemaEncoding") or ""
                        data = (base64.b64decode(ch["schema"]) if enc == "protobuf"
                                else ch["schema"].encode())
                        # mcap_protobuf caches its classes by schema id: one id each.
                        ch["_schema"] = Schema(next_sub, data, enc, ch["schemaName"])
                        channels[next_sub] = ch
                        subs.append({"id": next_sub, "channelId": ch["id"]})
                        next_sub += 1
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            opcode, sub_id, log_time = struct.unpack_from("<BIQ", raw)
            if opcode != 1 or sub_id not in channels:
                continue
            ch = channels[sub_id]
            topic = ch["topic"]
            out.schemas[topic] = ch["schemaName"]
            out.messages.setdefault(topic, []).append(
                (log_time, decode(ch["encoding"], ch["_schema"], raw[13:])))
            out.arrivals.setdefault(topic, []).append(time.monotonic())
    return out


def capture_live(host: str, port: int, until_s: float, connect_s: float = 60.0
                 ) -> LiveCapture:
    """Subscribe to every channel the server advertises and record for ``until_s``
    (or until it closes), trying to connect for up to ``connect_s``."""
    return asyncio.run(_capture(f"ws://{host}:{port}", until_s, connect_s))


def watch(args: list[str], port: int, until_s: float, timeout_s: float = 240.0
          ) -> tuple[LiveCapture, int, str]:
    """Run ``args`` (a command serving the live view on 127.0.0.1:``port``) with a client
    capturing it the whole time (`capture_live`); (the capture, its exit code, stderr)."""
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    box: dict = {}
    worker = threading.Thread(target=lambda: box.update(
        capture=capture_live("127.0.0.1", port, until_s=until_s)))
    worker.start()
    try:
        _, stderr = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    worker.join(timeout=30)
    return box.get("capture", LiveCapture()), proc.returncode, stderr
