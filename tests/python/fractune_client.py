#!/usr/bin/env python3
"""A fractune client in Python over iceoryx2 shared memory (PyPI iceoryx2==0.10.0,
the same version as the daemon's crate).

It subscribes to an axis's telemetry, reads N samples (checking that none is
lost), then optionally asks the daemon for a retune over the control service
and waits for the result on the axis's event service, without polling.

    pip install iceoryx2==0.10.0
    python3 tests/python/fractune_client.py --prefix fractune --axis servo --samples 1000
    python3 tests/python/fractune_client.py --axis vtol --tune step --json

The ctypes layouts mirror daemon/src/ipc (field for field, same type names).
"""

import argparse
import ctypes
import json
import math
import sys
import time

import iceoryx2 as iox2

TELEMETRY_BUFFER = 1024  # daemon/src/ipc/mod.rs TELEMETRY_BUFFER: the QoS must match
NAME_LEN = 32
MESSAGE_LEN = 256

KIND_STATUS, KIND_TUNE = 2, 4
METHODS = {"default": 0, "relay": 1, "sine": 2, "step": 3}
RETUNE = {0: "idle", 1: "running", 2: "designing", 3: "staged", 4: "failed"}
EVENT_STAGED, EVENT_FAILED = 1, 2
GATE_PASSED = 1 << 8


class Telemetry(ctypes.Structure):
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
        return "FractuneTelemetry"


class Request(ctypes.Structure):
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
        return "FractuneRequest"


class Response(ctypes.Structure):
    _fields_ = [
        ("code", ctypes.c_uint32),
        ("mode", ctypes.c_uint32),
        ("ticks", ctypes.c_uint64),
        ("setpoint", ctypes.c_double),
        ("measurement", ctypes.c_double),
        ("output", ctypes.c_double),
        ("rate_hz", ctypes.c_double),
        ("retune", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("stage_id", ctypes.c_uint64),
        ("active_id", ctypes.c_uint64),
        ("elapsed_s", ctypes.c_double),
        ("staged_pm_deg", ctypes.c_double),
        ("staged_gm_db", ctypes.c_double),
        ("staged_gm_decrease_db", ctypes.c_double),
        ("drive_samples", ctypes.c_uint64),
        ("drive_errors", ctypes.c_uint64),
        ("drive_exceptions", ctypes.c_uint64),
        ("drive_connects", ctypes.c_uint64),
        ("drive_connected", ctypes.c_uint32),
        ("drive_last_error", ctypes.c_uint32),
        ("drive_status", ctypes.c_uint32),
        ("drive_emcy", ctypes.c_uint32),
        ("outcome", ctypes.c_uint32),
        ("persisted", ctypes.c_uint32),
        ("outcome_id", ctypes.c_uint64),
        ("overruns", ctypes.c_uint64),
        ("planned_s", ctypes.c_double),
        ("experiment_stage", ctypes.c_uint32),
        ("experiment_done", ctypes.c_uint32),
        ("experiment_total", ctypes.c_uint32),
        ("skipped", ctypes.c_uint64),
        ("periods", ctypes.c_uint64),
        ("period_p50_us", ctypes.c_double),
        ("period_p99_us", ctypes.c_double),
        ("period_max_us", ctypes.c_double),
        ("validations_passed", ctypes.c_uint64),
        ("validation_rollbacks", ctypes.c_uint64),
        ("last_retune_s", ctypes.c_double),
        ("checked", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("message", ctypes.c_uint8 * MESSAGE_LEN),
    ]

    @staticmethod
    def type_name() -> str:
        return "FractuneResponse"


def text(buf) -> str:
    raw = bytes(buf)
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def packed(name: str):
    data = name.encode()
    if len(data) > NAME_LEN:
        raise SystemExit(f"axis name {name!r} is longer than {NAME_LEN} bytes")
    return (ctypes.c_uint8 * NAME_LEN)(*data)


def finite_or_none(v: float):
    return v if math.isfinite(v) else None


def margin(v: float):
    """A margin in dB: the number, "infinite" (no limit), or None (unknown)."""
    if math.isnan(v):
        return None
    return v if math.isfinite(v) else ("infinite" if v > 0 else "-infinite")


class Client:
    def __init__(self, prefix: str):
        iox2.set_log_level(iox2.LogLevel.Error)
        self.prefix = prefix
        self.node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(f"fractune-py-{id(self)}"))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        service = (
            self.node.service_builder(iox2.ServiceName.new(f"{prefix}/control"))
            .request_response(Request, Response)
            .open_or_create()
        )
        self.client = service.client_builder().create()
        self._control = service

    def call(self, request: Request, timeout_s: float = 3.0) -> Response:
        """Sends a request and waits for the reply (resending while the daemon
        is not reachable yet)."""
        deadline = time.monotonic() + timeout_s
        while True:
            pending = self.client.send_copy(request)
            round_end = time.monotonic() + 0.2
            while time.monotonic() < round_end:
                reply = pending.receive()
                if reply is not None:
                    r = Response.from_buffer_copy(reply.payload().contents)
                    reply.delete()
                    pending.delete()
                    return r
                time.sleep(0.001)
            pending.delete()
            if time.monotonic() > deadline:
                raise SystemExit(f"no reply from a daemon under prefix {self.prefix!r}")

    def request(self, kind: int, axis: str, method: str = "default", wc=None, pm=None, amplitude=None):
        nan = float("nan")
        r = Request(
            kind=kind,
            method=METHODS[method],
            axis=packed(axis),
            value=0.0,
            wc_rad_s=nan if wc is None else wc,
            pm_deg=nan if pm is None else pm,
            amplitude=nan if amplitude is None else amplitude,
        )
        reply = self.call(r)
        if reply.code != 0:
            raise SystemExit(f"refused ({reply.code}): {text(reply.message)}")
        return reply

    def telemetry(self, axis: str, samples: int, timeout_s: float = 5.0):
        service = (
            self.node.service_builder(iox2.ServiceName.new(f"{self.prefix}/{axis}/telemetry"))
            .publish_subscribe(Telemetry)
            .subscriber_max_buffer_size(TELEMETRY_BUFFER)
            .history_size(0)
            .open_or_create()
        )
        sub = service.subscriber_builder().buffer_size(TELEMETRY_BUFFER).create()
        got, gaps, last_seq, errors = 0, 0, None, []
        deadline = time.monotonic() + timeout_s
        while got < samples:
            sample = sub.receive()
            if sample is None:
                if time.monotonic() > deadline:
                    raise SystemExit(f"telemetry of {axis!r} stopped after {got} samples")
                time.sleep(0.0005)
                continue
            s = Telemetry.from_buffer_copy(sample.payload().contents)
            sample.delete()
            if last_seq is not None and s.seq != last_seq + 1:
                gaps += s.seq - last_seq - 1
            last_seq = s.seq
            errors.append(abs(s.error))
            got += 1
            deadline = time.monotonic() + timeout_s
        return {"samples": got, "lost": gaps, "last_seq": last_seq,
                "mean_abs_error": sum(errors) / len(errors)}

    def tune_and_wait(self, axis: str, method: str, timeout_s: float, **params):
        events = (
            self.node.service_builder(iox2.ServiceName.new(f"{self.prefix}/{axis}/events"))
            .event()
            .open_or_create()
        )
        listener = events.listener_builder().create()  # before the request: no event is missed
        started = self.request(KIND_TUNE, axis, method, **params)
        stage = started.stage_id
        deadline = time.monotonic() + timeout_s
        woken_by = []
        while True:
            status = self.request(KIND_STATUS, axis)
            if status.stage_id != stage or status.retune in (0, 3, 4):
                # The event that announced it may have come after the last
                # wait and before this status: collect what is pending.
                for ev in listener.timed_wait(iox2.Duration.from_secs_f64(0.1)):
                    woken_by.append(ev.id.as_value)
                break
            if time.monotonic() > deadline:
                raise SystemExit(f"retune #{stage} still {RETUNE[status.retune]} after {timeout_s} s")
            for ev in listener.timed_wait(iox2.Duration.from_secs_f64(1.0)):
                woken_by.append(ev.id.as_value)
        return {
            "stage_id": stage,
            "retune": RETUNE.get(status.retune, "unknown"),
            "gate_passed": bool(status.flags & GATE_PASSED),
            "staged_pm_deg": finite_or_none(status.staged_pm_deg),
            "staged_gm_db": margin(status.staged_gm_db),
            "staged_gm_decrease_db": margin(status.staged_gm_decrease_db),
            "events": woken_by,
            "message": text(status.message),
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", default="fractune")
    ap.add_argument("--axis", default="servo")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--tune", choices=sorted(METHODS), help="then request a retune with this method")
    ap.add_argument("--wc", type=float)
    ap.add_argument("--pm", type=float)
    ap.add_argument("--amplitude", type=float)
    ap.add_argument("--timeout", type=float, default=900.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    c = Client(a.prefix)
    out = {"axis": a.axis, "telemetry": c.telemetry(a.axis, a.samples)}
    status = c.request(KIND_STATUS, a.axis)
    out["status"] = {"ticks": status.ticks, "rate_hz": status.rate_hz, "active_id": status.active_id,
                     "setpoint": status.setpoint, "measurement": status.measurement}
    if a.tune:
        out["tune"] = c.tune_and_wait(a.axis, a.tune, a.timeout, wc=a.wc, pm=a.pm, amplitude=a.amplitude)
    if a.json:
        print(json.dumps(out))
    else:
        t = out["telemetry"]
        print(f"{a.axis}: {t['samples']} samples, {t['lost']} lost, mean |e| {t['mean_abs_error']:.5f}")
        if "tune" in out:
            r = out["tune"]
            print(f"retune #{r['stage_id']}: {r['retune']} (PM {r['staged_pm_deg']}, gate "
                  f"{'passed' if r['gate_passed'] else 'refused'}) {r['message']}")
    if "tune" in out and out["tune"]["retune"] != "staged":
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
