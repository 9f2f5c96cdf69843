"""The IPC wire of fractune: ctypes mirrors of daemon/src/ipc (`#[repr(C)]`).

Every type name carries the wire version (``FractuneRequest.v4``): iceoryx2
refuses to open a service whose types differ, so a client and a daemon of
different versions never exchange garbage. The repository's test compares
:func:`layouts` with ``fractune ctl layouts`` field for field.
"""

from __future__ import annotations

import ctypes
import math
from typing import Any

#: The wire version this client speaks (daemon/src/ipc/wire.rs ``VERSION``).
WIRE_VERSION = 4

NAME_LEN = 32
MESSAGE_LEN = 256
#: Subscriber buffer of the telemetry service: the QoS must match the daemon's.
TELEMETRY_BUFFER = 1024
#: The loop's setpoint-stream subscriber buffer, and the publishers one stream admits.
SETPOINT_BUFFER = 256
SETPOINT_PUBLISHERS = 4

CODES = {
    "ok": 0, "unknown-axis": 1, "invalid": 2, "busy": 3, "nothing": 4,
    "refused": 5, "failed": 6, "not-settled": 7, "nothing-staged": 8,
}
KINDS = {
    "list": 1, "status": 2, "setpoint": 3, "tune": 4, "abort": 5,
    "apply": 6, "rollback": 7, "report": 8, "rearm": 9,
}
METHODS = {"default": 0, "relay": 1, "sine": 2, "step": 3}
FLAGS = {"validating": 1 << 2, "gate_passed": 1 << 8, "can_roll_back": 1 << 9, "settled": 1 << 10}
EVENTS = {
    "staged": 1, "failed": 2, "fault": 3, "applied": 4,
    "rolled_back": 5, "validated": 6, "rearmed": 7,
}
TICK_FLAGS = {"clamped": 1, "overrun": 1 << 1, "validating": 1 << 2}
RETUNE = {0: "idle", 1: "running", 2: "designing", 3: "staged", 4: "failed"}
MODES = {0: "controller", 1: "experiment", 2: "safe"}
OUTCOMES = {
    0: "none", 1: "applying", 2: "applied", 3: "validated", 4: "refused",
    5: "rolled-back", 6: "validation-rollback", 7: "not-persisted",
}
CHECKED = {0: "passed", 1: "unchecked: no model", 2: "unchecked: forced"}
#: Why an axis holds its safe output (not on the reply: in the status message).
FAULTS = {0: "none", 1: "stale-feedback", 2: "drive-fault", 3: "waiting-for-drive"}


class Telemetry(ctypes.Structure):
    """One telemetry sample (``{prefix}/{axis}/telemetry``), one per tick."""

    _fields_ = [
        ("time_ns", ctypes.c_uint64),
        ("seq", ctypes.c_uint64),
        ("setpoint", ctypes.c_double),
        ("measurement", ctypes.c_double),
        ("output", ctypes.c_double),
        ("error", ctypes.c_double),
        ("mode", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("tick", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return f"FractuneTelemetry.v{WIRE_VERSION}"


class Request(ctypes.Structure):
    """A control request (``{prefix}/control``)."""

    _fields_ = [
        ("kind", ctypes.c_uint32),
        ("method", ctypes.c_uint32),
        ("axis", ctypes.c_uint8 * NAME_LEN),
        ("value", ctypes.c_double),
        ("wc_rad_s", ctypes.c_double),
        ("pm_deg", ctypes.c_double),
        ("amplitude", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return f"FractuneRequest.v{WIRE_VERSION}"


class RetuneStatus(ctypes.Structure):
    """A reply's retune part (``Response.retune``)."""

    _fields_ = [
        ("state", ctypes.c_uint32),
        ("experiment_stage", ctypes.c_uint32),
        ("stage_id", ctypes.c_uint64),
        ("elapsed_s", ctypes.c_double),
        ("planned_s", ctypes.c_double),
        ("experiment_done", ctypes.c_uint32),
        ("experiment_total", ctypes.c_uint32),
        ("staged_pm_deg", ctypes.c_double),
        ("staged_gm_db", ctypes.c_double),
        ("staged_gm_decrease_db", ctypes.c_double),
        ("last_retune_s", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return f"FractuneRetuneStatus.v{WIRE_VERSION}"


class ControllerStatus(ctypes.Structure):
    """A reply's controller part (``Response.controller``)."""

    _fields_ = [
        ("active_id", ctypes.c_uint64),
        ("outcome_id", ctypes.c_uint64),
        ("outcome", ctypes.c_uint32),
        ("persisted", ctypes.c_uint32),
        ("checked", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("validations_passed", ctypes.c_uint64),
        ("validation_rollbacks", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return f"FractuneControllerStatus.v{WIRE_VERSION}"


class DriveStatus(ctypes.Structure):
    """A reply's drive part (``Response.drive``)."""

    _fields_ = [
        ("samples", ctypes.c_uint64),
        ("errors", ctypes.c_uint64),
        ("exceptions", ctypes.c_uint64),
        ("connects", ctypes.c_uint64),
        ("connected", ctypes.c_uint32),
        ("last_error", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("emcy", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return f"FractuneDriveStatus.v{WIRE_VERSION}"


class TimingStatus(ctypes.Structure):
    """A reply's timing part (``Response.timing``)."""

    _fields_ = [
        ("periods", ctypes.c_uint64),
        ("overruns", ctypes.c_uint64),
        ("skipped", ctypes.c_uint64),
        ("p50_us", ctypes.c_double),
        ("p99_us", ctypes.c_double),
        ("max_us", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return f"FractuneTimingStatus.v{WIRE_VERSION}"


class StreamStatus(ctypes.Structure):
    """A reply's setpoint-stream part (``Response.stream``): counters since
    the daemon started, the tracking error since the stream started."""

    _fields_ = [
        ("received", ctypes.c_uint64),
        ("applied", ctypes.c_uint64),
        ("late", ctypes.c_uint64),
        ("lost", ctypes.c_uint64),
        ("out_of_order", ctypes.c_uint64),
        ("out_of_range", ctypes.c_uint64),
        ("held", ctypes.c_uint64),
        ("error_ticks", ctypes.c_uint64),
        ("mse", ctypes.c_double),
        ("max_error", ctypes.c_double),
        ("task_mse_x", ctypes.c_double),
        ("task_mse_y", ctypes.c_double),
        ("task_samples", ctypes.c_uint64),
        ("state", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return f"FractuneStreamStatus.v{WIRE_VERSION}"


class SetpointSample(ctypes.Structure):
    """One sample of a streamed trajectory (``{prefix}/{axis}/setpoints``):
    due at ``time_ns`` (CLOCK_MONOTONIC), numbered from 1."""

    _fields_ = [
        ("time_ns", ctypes.c_uint64),
        ("seq", ctypes.c_uint64),
        ("value", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return f"FractuneSetpoint.v{WIRE_VERSION}"


#: A stream's state (``StreamStatus.state``).
STREAM_STATES = {0: "idle", 1: "following", 2: "stopped"}


class Response(ctypes.Structure):
    """A control reply: a code, the loop's values, one part each for the
    retune, the controller, the drive, the timing and the setpoint stream,
    and a message."""

    _fields_ = [
        ("code", ctypes.c_uint32),
        ("mode", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("ticks", ctypes.c_uint64),
        ("setpoint", ctypes.c_double),
        ("measurement", ctypes.c_double),
        ("output", ctypes.c_double),
        ("rate_hz", ctypes.c_double),
        ("retune", RetuneStatus),
        ("controller", ControllerStatus),
        ("drive", DriveStatus),
        ("timing", TimingStatus),
        ("stream", StreamStatus),
        ("message", ctypes.c_uint8 * MESSAGE_LEN),
    ]

    @staticmethod
    def type_name() -> str:
        return f"FractuneResponse.v{WIRE_VERSION}"


STRUCTURES: tuple[type[ctypes.Structure], ...] = (
    Telemetry, Request, Response, RetuneStatus, ControllerStatus, DriveStatus, TimingStatus,
    StreamStatus, SetpointSample,
)


def layouts() -> dict[str, Any]:
    """This client's wire, in the form ``fractune ctl layouts`` prints."""
    types = {}
    for s in STRUCTURES:
        fields = []
        for entry in s._fields_:
            name = entry[0]
            f = getattr(s, name)
            fields.append({"name": name, "offset": f.offset, "size": f.size})
        type_name: str = getattr(s, "type_name")()
        types[type_name] = {"size": ctypes.sizeof(s), "align": ctypes.alignment(s), "fields": fields}
    return {
        "wire_version": WIRE_VERSION,
        "types": types,
        "constants": {"NAME_LEN": NAME_LEN, "MESSAGE_LEN": MESSAGE_LEN, "TELEMETRY_BUFFER": TELEMETRY_BUFFER,
                      "SETPOINT_BUFFER": SETPOINT_BUFFER, "SETPOINT_PUBLISHERS": SETPOINT_PUBLISHERS},
        "codes": CODES,
        "kinds": KINDS,
        "methods": METHODS,
        "modes": {name: code for code, name in MODES.items()},
        "tick_flags": TICK_FLAGS,
        "flags": FLAGS,
        "events": EVENTS,
        "retune_states": {name: code for code, name in RETUNE.items()},
        "outcomes": {name: code for code, name in OUTCOMES.items()},
        "checked": {name: code for code, name in CHECKED.items()},
        "faults": {name: code for code, name in FAULTS.items()},
    }


def unpack(buf: Any) -> str:
    """A NUL-padded UTF-8 field as text."""
    return bytes(buf).split(b"\0", 1)[0].decode("utf-8", "replace")


def pack_name(name: str) -> Any:
    """An axis name as the wire's NUL-padded bytes (at most NAME_LEN)."""
    from .errors import Invalid

    data = name.encode()
    if not data or len(data) > NAME_LEN or b"\0" in data:
        raise Invalid(CODES["invalid"], f"axis name {name!r} must be 1 to {NAME_LEN} bytes without NUL", name)
    return (ctypes.c_uint8 * NAME_LEN)(*data)


def finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


def margin(v: float) -> float | str | None:
    """A margin in dB: the number, ``"infinite"`` (no limit), or None (unknown)."""
    if math.isnan(v):
        return None
    return v if math.isfinite(v) else ("infinite" if v > 0 else "-infinite")
