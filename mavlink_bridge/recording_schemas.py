"""The payload formats of a recording's channels, shared by its writer and its readers.

`rescue.MavlinkFrame`, the protobuf message of ``/mavlink/raw`` (its ``FileDescriptorSet`` built
in code, no protoc and no .proto file: ``bytes data = 1; string link = 2; Direction direction = 3;
uint64 time_unix_nano = 4;``), with the `direction` values; the JSON schemas of the controller's
topics; and `summary_message`, which brings a run's summary to its schema. `mavlink_bridge.recorder`
writes with them and re-exports them; `mavlink_bridge.replay` reads against them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

MAVLINK_FRAME_SCHEMA = "rescue.MavlinkFrame"
DIRECTIONS = {"rx": 1, "tx": 2}
"""`direction` argument → `rescue.MavlinkFrame.Direction` value (0 is DIRECTION_UNSPECIFIED)."""


def mavlink_frame_descriptor() -> descriptor_pb2.FileDescriptorSet:
    """The `FileDescriptorSet` of `rescue.MavlinkFrame`, built in code (no protoc, no .proto file)."""
    fds = descriptor_pb2.FileDescriptorSet()
    proto = fds.file.add(name="rescue/mavlink_frame.proto", package="rescue", syntax="proto3")
    msg = proto.message_type.add(name="MavlinkFrame")
    enum = msg.enum_type.add(name="Direction")
    for name, number in [("DIRECTION_UNSPECIFIED", 0), ("RX", 1), ("TX", 2)]:
        enum.value.add(name=name, number=number)
    field = descriptor_pb2.FieldDescriptorProto
    for number, (name, kind) in enumerate(
        [
            ("data", field.TYPE_BYTES),
            ("link", field.TYPE_STRING),
            ("direction", field.TYPE_ENUM),
            ("time_unix_nano", field.TYPE_UINT64),
        ],
        start=1,
    ):
        f = msg.field.add(name=name, number=number, type=kind, label=field.LABEL_OPTIONAL)
        if kind == field.TYPE_ENUM:
            f.type_name = ".rescue.MavlinkFrame.Direction"
    return fds


def _mavlink_frame_class() -> type:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(mavlink_frame_descriptor().file[0])
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(MAVLINK_FRAME_SCHEMA))


MavlinkFrame = _mavlink_frame_class()
"""The generated protobuf class of `rescue.MavlinkFrame`."""


def _array(kind: str) -> dict:
    return {"type": "array", "items": {"type": kind}}


def _object(title: str | None = None, **properties: dict) -> dict:
    schema = {"type": "object", "properties": properties}
    return {"title": title, **schema} if title else schema


# JSON schemas of the controller's channels: Foxglove offers their fields in message paths.
# One type per field and per array item: the viewers' JSON-schema parser (Lichtblick's, Foxglove's)
# rejects a union such as ["number", "null"] and then drops the whole topic. So no payload field is
# ever null: a task without a result has latency_s 0 with answered false (see docs/foxglove.md).
# Other JSON topics are written schemaless. Fields beyond these are allowed.
_INT, _NUM, _STR, _BOOL = ({"type": k} for k in ("integer", "number", "string", "boolean"))
_SLOT_RECORD = _object(
    slot=_INT,
    areas=_array("integer"),
    target=_array("integer"),
    target_name=_array("string"),
    local_share=_array("number"),
    latency_s=_array("number"),
    answered=_array("boolean"),
    success=_array("boolean"),
    energy_wh=_array("number"),
    queue_wh=_array("number"),
    alive=_array("boolean"),
    status=_array("string"),
    reason=_array("string"),
)
JSON_SCHEMAS: dict[str, dict] = {
    "/controller/decisions": _object(
        "rescue.ControllerDecisions",
        slot=_INT,
        area=_array("integer"),
        target=_array("integer"),
        target_name=_array("string"),
        local_share=_array("number"),
        alive=_array("boolean"),
    ),
    "/controller/queues": _object(
        "rescue.ControllerQueues", slot=_INT, queue_wh=_array("number"), energy_wh=_array("number"), budget_wh=_NUM
    ),
    "/controller/latency": _object(
        "rescue.ControllerLatency",
        slot=_INT,
        latency_s=_array("number"),
        answered=_array("boolean"),
        success=_array("boolean"),
        status=_array("string"),
        reason=_array("string"),
        completion=_NUM,
    ),
    "/controller/summary": _object(
        "rescue.ControllerSummary",
        scenario=_STR,
        policy=_STR,
        seed=_INT,
        slots={"type": "array", "items": _SLOT_RECORD},
        lost=_object(),
        mean_latency_s=_NUM,
        answered=_INT,
        tasks=_object(),
        wall_s=_NUM,
        sim_speed=_NUM,
        frames=_object(),
        rejected=_object(),
    ),
    "/mavlink/decoded": _object(
        "rescue.MavlinkDecoded", link=_STR, direction=_STR, sysid=_INT, compid=_INT, msg=_STR, fields=_object()
    ),
}


def summary_message(summary: Mapping) -> dict:
    """`LiveSummary.to_dict()` as written on /controller/summary: no nulls (see JSON_SCHEMAS).

    A slot's missing latency becomes 0 with `answered` false (its `status` and `reason` say why); a
    mean over no task becomes 0 with `answered` (the number of tasks with a result) 0, and an unknown
    `sim_speed` 0."""
    slots = []
    answered = 0
    for rec in summary.get("slots", []):
        lat = list(rec.get("latency_s", []))
        got = [v is not None and math.isfinite(v) for v in lat]
        answered += sum(got)
        slots.append({**rec, "latency_s": [float(v) if ok else 0.0 for v, ok in zip(lat, got)], "answered": got})

    def finite(key: str) -> float:
        v = summary.get(key)
        return float(v) if v is not None and math.isfinite(v) else 0.0

    return {
        **summary,
        "slots": slots,
        "mean_latency_s": finite("mean_latency_s"),
        "answered": answered,
        **({"sim_speed": finite("sim_speed")} if "sim_speed" in summary else {}),
    }
