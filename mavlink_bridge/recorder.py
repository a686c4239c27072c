"""The one writer of a run's recording: raw MAVLink both ways plus Foxglove views, in one MCAP file.

Library: **foxglove-sdk** (``import foxglove``), not ``foxglove-schemas-protobuf`` + the Python
``mcap`` writer. Both can write chunked, zstd-compressed, indexed MCAP and both can close a chunk
on demand (``flush()``), but only foxglove-sdk meets every requirement with one object:

- the well-known schemas (``foxglove.LocationFix``, ``foxglove.SceneUpdate``,
  ``foxglove.FrameTransforms``, ``foxglove.Log``) ship with it and are encoded in Rust;
- one ``foxglove.Context`` feeds both sinks, the MCAP writer and the Foxglove WebSocket server
  (``start_server``), so the live view shows exactly the recorded channels from the same
  ``log`` call; the Python ``mcap`` package has no live server;
- its writer is thread-safe (a Rust mutex), the Python ``mcap.writer.Writer`` is not;
- it is faster per message than the Python writer (see ``recorder_bench``).

The Python ``mcap`` reader (with ``mcap-protobuf-support`` for decoding) is what reads the files
back, in ``replay`` and in the tests, so the files are checked by an independent implementation.

A background thread calls ``MCAPWriter.flush()`` every ``flush_s`` seconds of wall time when
something was logged since the last flush; that closes the current chunk and writes it out, so a
process killed with SIGKILL leaves a file that a streaming reader reads up to its last flush
(the summary and footer are missing, so a seeking reader refuses it).

``/mavlink/raw`` carries ``rescue.MavlinkFrame`` (protobuf, its ``FileDescriptorSet`` built in
code in ``recording_schemas``, beside the JSON schemas of the controller's topics):
``bytes data = 1; string link = 2; Direction direction = 3; uint64 time_unix_nano = 4;``
with ``enum Direction { DIRECTION_UNSPECIFIED = 0; RX = 1; TX = 2; }``. Zero is left unspecified,
as protobuf's style guide asks, so a frame that lost its direction is never read as received.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import foxglove
from foxglove.channels import FrameTransformsChannel, LocationFixChannel, LogChannel, SceneUpdateChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    Color,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    LocationFix,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from .foxglove_scene import (
    MAP_FRAME,
    PALETTE,
    VehicleView,
    extent,
    fleet_entities,
    heading,
    pose,
    world_entities,
    yaw_quaternion,
)
from .live_view import SubprotocolBridge
from .recording_schemas import DIRECTIONS, JSON_SCHEMAS, MAVLINK_FRAME_SCHEMA, MavlinkFrame, mavlink_frame_descriptor
from .recording_schemas import summary_message as summary_message
from .write_failure import SDK_LOGGER, WriteFailureWatch, write_cause

RAW_TOPIC = "/mavlink/raw"
SCENE_TOPIC = "/scene"
FLEET_TOPIC = "/scene/fleet"
TF_TOPIC = "/tf"
EVENTS_TOPIC = "/events"
FLUSH_S = 2.0
"""Default wall-clock interval between forced chunk flushes."""
CHUNK_BYTES = 1 << 20
"""Target uncompressed chunk size; a chunk also closes at every flush."""

LOG_LEVELS = {
    "debug": LogLevel.Debug,
    "info": LogLevel.Info,
    "warning": LogLevel.Warning,
    "error": LogLevel.Error,
    "fatal": LogLevel.Fatal,
}


class RecordingError(ValueError):
    """A recording cannot be written or read (bad argument, closed recorder, not an MCAP file)."""


def _to_builtin(value: Any) -> Any:
    """`json.dumps` fallback for numpy scalars and arrays (anything with `tolist`/`item`)."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _finite(value: Any) -> Any:
    """`value` with NaN and ±inf replaced by None (JSON has no such numbers)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _encode_json(obj: Mapping) -> bytes:
    try:
        return json.dumps(obj, allow_nan=False, default=_to_builtin).encode()
    except ValueError:  # a NaN or inf somewhere: rare, so only then walk the object
        plain = json.loads(json.dumps(obj, default=_to_builtin))
        return json.dumps(_finite(plain), allow_nan=False).encode()


def _stamp(t: float | None) -> tuple[int, Timestamp]:
    """(log time in ns, Foxglove timestamp) for wall time `t` in seconds, now if None."""
    ns = time.time_ns() if t is None else int(round(t * 1e9))
    return ns, Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


class Recorder:
    """Writes one MCAP recording (and optionally serves it live); safe to call from several threads.

    ``counts[(link, direction)]`` is the number of raw frames written so far per link and
    direction. Calls after ``close()`` raise `RecordingError`. A failed write of the file (disk
    full, file-size limit) stops the recording: ``failure`` says what happened, later messages
    are dropped, ``close()`` still returns, and what was flushed before stays readable.
    """

    def __init__(
        self,
        path: Path,
        *,
        flush_s: float = FLUSH_S,
        live_port: int | None = None,
        metadata: dict[str, str] | None = None,
        vehicles: Sequence[str] = (),
        on_failure: Callable[[str], None] | None = None,
    ):
        """Open `path` for writing (it must not exist) and start the flush timer.

        live_port: also serve the channels over the Foxglove WebSocket protocol on
        127.0.0.1:live_port (0 picks a free port; see `live_port` afterwards).
        metadata: written as the MCAP metadata record "rescue-ctl".
        vehicles: names whose "/<vehicle>/fix" channels (and colours) exist from the start.
        on_failure: called once, with `failure`, when a write of the file fails (from the writing
        thread, with the recorder's lock held: it must not call the recorder).
        Every channel, these and the controller's JSON topics, is registered here, before any
        message: a live client that connects early is subscribed before slot 0 is written.
        """
        if not flush_s > 0:
            raise RecordingError(f"flush_s = {flush_s}: must be > 0")
        self.path = Path(path)
        if self.path.exists():
            raise RecordingError(f"{self.path}: already exists; a recording is never overwritten")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_s = float(flush_s)
        self.counts: dict[tuple[str, str], int] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._logged = 0  # messages logged, to skip flushes with nothing new
        self.failure: str | None = None
        self._on_failure = on_failure
        self._watch = WriteFailureWatch(self._failed)
        logging.getLogger(SDK_LOGGER).addFilter(self._watch)
        self._context = foxglove.Context()
        options = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=CHUNK_BYTES)
        self._writer = foxglove.open_mcap(self.path, context=self._context, writer_options=options)
        if metadata:
            self._writer.write_metadata("rescue-ctl", {str(k): str(v) for k, v in metadata.items()})
        self._writer.flush()  # header (and metadata) on disk at once: a file killed early is still MCAP
        self._server = None
        self._bridge = None
        self.live_port: int | None = None
        if live_port is not None:
            # The SDK's server on a private port, behind a bridge that also takes the protocol's
            # original subprotocol name, which Lichtblick offers (mavlink_bridge.live_view).
            try:
                self._bridge = SubprotocolBridge("127.0.0.1", live_port, upstream=0)
                self._server = foxglove.start_server(name="rescue-ctl", host="127.0.0.1", port=0, context=self._context)
            except (OSError, RuntimeError) as exc:  # a port that cannot be bound
                if self._bridge is not None:
                    self._bridge.close()
                self._writer.close()
                raise RecordingError(f"live view on port {live_port}: {exc}") from exc
            self._bridge.upstream = self._server.port
            self.live_port = self._bridge.port

        ctx = self._context
        schema = foxglove.Schema(
            name=MAVLINK_FRAME_SCHEMA, encoding="protobuf", data=mavlink_frame_descriptor().SerializeToString()
        )
        self._raw = foxglove.Channel(RAW_TOPIC, schema=schema, message_encoding="protobuf", context=ctx)
        self._scene = SceneUpdateChannel(SCENE_TOPIC, context=ctx)
        self._tf = FrameTransformsChannel(TF_TOPIC, context=ctx)
        self._fleet = SceneUpdateChannel(FLEET_TOPIC, context=ctx)
        self._extent = 0.0  # of the last world scene: the marker scale of `fleet`
        self._events = LogChannel(EVENTS_TOPIC, context=ctx)
        self._fixes: dict[str, LocationFixChannel] = {}
        self._json = {
            topic: foxglove.Channel(topic, schema=schema, context=ctx) for topic, schema in JSON_SCHEMAS.items()
        }
        self._colors: dict[str, Color] = {}
        self._rgb: dict[str, tuple[float, float, float]] = {}
        for vehicle in vehicles:
            self._fix_channel(vehicle)

        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
        self._flusher.start()

    # -- writing -------------------------------------------------------------------------------

    def raw(self, link: str, direction: str, data: bytes, t: float | None = None) -> None:
        """One raw MAVLink datagram as sent or received on `link`; direction "rx" or "tx"."""
        code = DIRECTIONS.get(direction)
        if code is None:
            raise RecordingError(f"direction = {direction!r}: must be 'rx' or 'tx'")
        ns = time.time_ns() if t is None else int(round(t * 1e9))
        msg = MavlinkFrame(data=bytes(data), link=link, direction=code, time_unix_nano=ns)
        encoded = msg.SerializeToString()
        key = (link, direction)
        with self._lock:
            if not self._writable():
                return
            self._raw.log(encoded, log_time=ns)
            self.counts[key] = self.counts.get(key, 0) + 1
            self._logged += 1

    def json(self, topic: str, obj: Mapping, t: float | None = None) -> None:
        """One JSON object on `topic` (numpy values are converted; NaN and inf become null)."""
        if not topic.startswith("/"):
            raise RecordingError(f"topic = {topic!r}: must start with '/'")
        if not isinstance(obj, Mapping):
            raise RecordingError(f"{topic}: a JSON message must be an object, not {type(obj).__name__}")
        ns, _ = _stamp(t)
        data = _encode_json(obj)
        with self._lock:
            if not self._writable():
                return
            channel = self._json.get(topic)
            if channel is None:
                channel = foxglove.Channel(topic, schema=JSON_SCHEMAS.get(topic), context=self._context)
                self._json[topic] = channel
            channel.log(data, log_time=ns)
            self._logged += 1

    def location(self, vehicle: str, lat: float, lon: float, alt: float, t: float | None = None) -> None:
        """A `foxglove.LocationFix` on "/<vehicle>/fix": latitude and longitude in degrees, altitude in m."""
        ns, stamp = _stamp(t)
        with self._lock:
            if not self._writable():
                return
            channel = self._fix_channel(vehicle)
            fix = LocationFix(
                timestamp=stamp,
                frame_id=vehicle,
                latitude=float(lat),
                longitude=float(lon),
                altitude=float(alt),
                color=self._color(vehicle),
            )
            channel.log(fix, log_time=ns)
            self._logged += 1

    def scene(
        self,
        *,
        obstacles: list[tuple[float, float, float, float]] | None = None,
        subareas: list[tuple[float, float, float, float]] | None = None,
        gers: list[tuple[float, float, float]] | None = None,
        trajectories: dict[str, list[tuple[float, float, float]]] | None = None,
        airship: tuple[float, float, float] | None = None,
        t: float | None = None,
    ) -> None:
        """The world as a `foxglove.SceneUpdate` on "/scene" in frame "map" (local ENU metres).

        obstacles: (x, y, radius, height) → cylinders standing on z = 0 (true size) in discs
        legible at zone scale; subareas: (x0, y0, x1, y1) → outlines at z = 0; gers: (x, y,
        available_fraction) → boxes, red at 0 available compute, green at 1; airship: (x, y, z);
        trajectories: vehicle → [(x, y, z), …] → one line strip per vehicle.
        Each group is one entity ("obstacles", "subareas", "gers", "airship", "trajectory/<vehicle>"),
        which replaces the previous one of the same id; a group left None is not sent. Marker sizes
        follow the zone's extent (`mavlink_bridge.foxglove_scene`), which `fleet` reuses.
        """
        ns, stamp = _stamp(t)
        if obstacles is not None or subareas is not None or gers is not None:
            self._extent = _extent(obstacles, subareas, gers)
        entities = world_entities(
            stamp, obstacles=obstacles, subareas=subareas, gers=gers, airship=airship, zone_extent=self._extent
        )
        with self._lock:
            if not self._writable():
                return
            for vehicle, points in (trajectories or {}).items():
                entities.append(
                    SceneEntity(
                        timestamp=stamp,
                        frame_id=MAP_FRAME,
                        id=f"trajectory/{vehicle}",
                        lines=[
                            LinePrimitive(
                                type=LinePrimitiveLineType.LineStrip,
                                pose=_pose(0, 0, 0),
                                thickness=3.0,
                                scale_invariant=True,
                                color=self._color(vehicle),
                                points=[Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in points],
                            )
                        ],
                    )
                )
            self._scene.log(SceneUpdate(entities=entities), log_time=ns)
            self._logged += 1

    def fleet(self, vehicles: Mapping[str, VehicleView], t: float | None = None) -> None:
        """Where the whole fleet is now: one `foxglove.SceneUpdate` on "/scene/fleet" (each UAV as a
        labelled arrow, its trajectory, served subarea and offload line) and ONE
        `foxglove.FrameTransforms` on "/tf" with map → <vehicle> for every vehicle, so that the
        last message of each, which a viewer shows after a seek, holds every UAV."""
        ns, stamp = _stamp(t)
        with self._lock:
            if not self._writable():
                return
            for name in vehicles:
                self._color(name)
            colors = {name: self._rgb[name] for name in vehicles}
            self._fleet.log(SceneUpdate(entities=fleet_entities(stamp, vehicles, colors, self._extent)), log_time=ns)
            self._tf.log(
                FrameTransforms(
                    transforms=[
                        FrameTransform(
                            timestamp=stamp,
                            parent_frame_id=MAP_FRAME,
                            child_frame_id=name,
                            translation=Vector3(x=float(v.position[0]), y=float(v.position[1]), z=float(v.position[2])),
                            rotation=yaw_quaternion(heading(v.track, v.position)),
                        )
                        for name, v in vehicles.items()
                    ]
                ),
                log_time=ns,
            )
            self._logged += 2

    def transforms(self, poses: Mapping[str, tuple[float, ...]], t: float | None = None) -> None:
        """`foxglove.FrameTransforms` map → <vehicle> on "/tf"; pose (x, y, z, qx, qy, qz, qw) in ENU."""
        ns, stamp = _stamp(t)
        msg = FrameTransforms(
            transforms=[
                FrameTransform(
                    timestamp=stamp,
                    parent_frame_id=MAP_FRAME,
                    child_frame_id=vehicle,
                    translation=Vector3(x=x, y=y, z=z),
                    rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
                )
                for vehicle, (x, y, z, qx, qy, qz, qw) in poses.items()
            ]
        )
        with self._lock:
            if not self._writable():
                return
            self._tf.log(msg, log_time=ns)
            self._logged += 1

    def log(self, level: str, message: str, name: str = "controller", t: float | None = None) -> None:
        """A `foxglove.Log` on "/events"; level "debug" | "info" | "warning" | "error" | "fatal"."""
        fox_level = LOG_LEVELS.get(level)
        if fox_level is None:
            raise RecordingError(f"level = {level!r}: must be one of {', '.join(LOG_LEVELS)}")
        ns, stamp = _stamp(t)
        with self._lock:
            if not self._writable():
                return
            self._events.log(Log(timestamp=stamp, level=fox_level, message=message, name=name), log_time=ns)
            self._logged += 1

    # -- lifetime ------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the flush timer and the live server, and finish the file (summary, footer). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._flusher.join()
        if self._server is not None:
            self._bridge.close()
            self._server.stop()
        try:
            self._writer.close()
        except (RuntimeError, OSError) as exc:  # the summary and footer could not be written
            self._failed(str(exc))
        logging.getLogger(SDK_LOGGER).removeFilter(self._watch)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- internals -----------------------------------------------------------------------------

    def _flush_loop(self) -> None:
        flushed = 0
        while not self._stop.wait(self.flush_s):
            logged = self._logged
            if logged != flushed:
                # The Rust writer locks itself; holding our lock here would stall loggers while
                # the chunk compresses. close() joins this thread before closing the writer.
                try:
                    self._writer.flush()
                except (RuntimeError, OSError) as exc:
                    self._failed(str(exc))
                    return
                flushed = logged

    def _fix_channel(self, vehicle: str) -> LocationFixChannel:
        channel = self._fixes.get(vehicle)
        if channel is None:
            channel = self._fixes[vehicle] = LocationFixChannel(f"/{vehicle}/fix", context=self._context)
            self._color(vehicle)  # colours in order of registration: uav0 blue, uav1 orange, ...
        return channel

    def _writable(self) -> bool:
        """Whether a message may be written: raises once closed; False once a write of the file failed."""
        if self._closed:
            raise RecordingError(f"{self.path}: the recorder is closed")
        return self.failure is None

    def _failed(self, detail: str) -> None:
        """A write of the file failed (disk full, file-size limit): stop writing, say so once.

        Called from inside a logging call of the SDK's writer, with `_lock` held: it takes no lock
        and writes nothing. What was flushed before stays readable (`rescue-ctl recover`)."""
        if self.failure is not None:
            return
        self.failure = (
            f"{self.path}: writing stopped after {self._logged} messages: {write_cause(self.path, detail, CHUNK_BYTES)}"
        )
        if self._on_failure is not None:
            self._on_failure(self.failure)

    def _color(self, vehicle: str) -> Color:
        color = self._colors.get(vehicle)
        if color is None:
            r, g, b = self._rgb[vehicle] = PALETTE[len(self._colors) % len(PALETTE)]
            color = self._colors[vehicle] = Color(r=r, g=g, b=b, a=1.0)
        return color


def _pose(x: float, y: float, z: float, yaw: float = 0.0) -> Pose:
    return pose(x, y, z, yaw)


_extent = extent
