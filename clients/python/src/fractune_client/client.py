"""Clients of the fractune daemon.

:func:`connect` picks the transport the way ``fractune ctl`` does: iceoryx2
shared memory directly (the daemon's own user, or a daemon named by prefix
or config), or the system service's socket ``/run/fractune-ctl.sock`` (a
user in the group ``fractune``, or the service's own user: its iceoryx2
files are in its private /tmp; iceoryx2 0.10 grants them to their owner only).
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import socket as _socket
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

from . import errors, wire

DEFAULT_SOCKET = "/run/fractune-ctl.sock"
GATEWAY_VERSION = 1


@dataclass(frozen=True)
class AxisStatus:
    """One axis as ``fractune ctl status --json`` describes it."""

    axis: str
    ticks: int
    rate_hz: float
    setpoint: float
    measurement: float
    output: float
    mode: str
    retune: str
    stage_id: int
    active_id: int
    checked: str
    gate_passed: bool
    validating: bool
    can_roll_back: bool
    settled: bool
    outcome: str
    outcome_id: int
    persisted: bool
    overruns: int
    staged_pm_deg: float | None
    staged_gm_db: float | str | None
    drive_connected: bool
    message: str
    #: The setpoint stream: state, counters since the daemon started, and
    #: the tracking error (mse, max_error) since the stream started.
    stream: dict[str, Any] | None = None

    @staticmethod
    def from_response(axis: str, r: wire.Response) -> AxisStatus:
        f = r.flags
        return AxisStatus(
            axis=axis, ticks=r.ticks, rate_hz=r.rate_hz, setpoint=r.setpoint,
            measurement=r.measurement, output=r.output,
            mode=wire.MODES.get(r.mode, "unknown"), retune=wire.RETUNE.get(r.retune.state, "unknown"),
            stage_id=r.retune.stage_id, active_id=r.controller.active_id,
            checked=wire.CHECKED.get(r.controller.checked, "unknown"),
            gate_passed=bool(f & wire.FLAGS["gate_passed"]), validating=bool(f & wire.FLAGS["validating"]),
            can_roll_back=bool(f & wire.FLAGS["can_roll_back"]), settled=bool(f & wire.FLAGS["settled"]),
            outcome=wire.OUTCOMES.get(r.controller.outcome, "unknown"), outcome_id=r.controller.outcome_id,
            persisted=r.controller.persisted != 0, overruns=r.timing.overruns,
            staged_pm_deg=wire.finite_or_none(r.retune.staged_pm_deg),
            staged_gm_db=wire.margin(r.retune.staged_gm_db),
            drive_connected=r.drive.connected != 0, message=wire.unpack(r.message),
            stream=_stream_of(r.stream),
        )

    @staticmethod
    def from_json(v: dict[str, Any]) -> AxisStatus:
        return AxisStatus(
            axis=v["axis"], ticks=v["ticks"], rate_hz=v["rate_hz"], setpoint=v["setpoint"],
            measurement=v["measurement"], output=v["output"], mode=v["mode"], retune=v["retune"],
            stage_id=v["stage_id"], active_id=v["active_id"], checked=v["checked"],
            gate_passed=v["gate_passed"], validating=v["validating"], can_roll_back=v["can_roll_back"],
            settled=v["settled"], outcome=v["outcome"], outcome_id=v["outcome_id"],
            persisted=v["persisted"], overruns=v["overruns"], staged_pm_deg=v["staged_pm_deg"],
            staged_gm_db=v["staged_gm_db"], drive_connected=v["drive"]["connected"], message=v["message"],
            stream=v.get("stream"),
        )


@dataclass(frozen=True)
class Sample:
    """One telemetry sample (one loop tick)."""

    time_ns: int
    seq: int
    setpoint: float
    measurement: float
    output: float
    error: float
    mode: str
    flags: int
    tick: int


@dataclass
class TuneResult:
    """How a retune ended (``wait=True``) or started."""

    stage_id: int
    retune: str
    gate_passed: bool
    staged_pm_deg: float | None
    staged_gm_db: float | str | None
    message: str
    events: list[int] = field(default_factory=list)


#: A progress callback: (seconds elapsed, the axis's status).
Progress = Callable[[float, AxisStatus], None]


class Client(Protocol):
    """What both transports offer."""

    def status(self, axis: str | None = None) -> list[AxisStatus]: ...
    def setpoint(self, axis: str, value: float) -> AxisStatus: ...
    def tune(self, axis: str, method: str = "default", *, wc: float | None = None,
             pm: float | None = None, amplitude: float | None = None, wait: bool = False,
             timeout_s: float = 900.0, progress: Progress | None = None) -> TuneResult: ...
    def abort(self, axis: str) -> AxisStatus: ...
    def apply(self, axis: str, expect_stage: int | None = None) -> AxisStatus: ...
    def rollback(self, axis: str) -> AxisStatus: ...
    def rearm(self, axis: str) -> AxisStatus: ...
    def report(self, axis: str) -> dict[str, Any]: ...
    def watch(self, axis: str, timeout_s: float = 5.0) -> Watch: ...


class Watch:
    """Telemetry of one axis: iterate for samples; ``lost`` counts the
    samples missing between consecutive sequence numbers."""

    def __init__(self, next_sample: Callable[[], Sample | None], close: Callable[[], None],
                 axis: str, timeout_s: float) -> None:
        self._next = next_sample
        self._close = close
        self.axis = axis
        self.timeout_s = timeout_s
        self.received = 0
        self.lost = 0
        self._last_seq: int | None = None

    def __iter__(self) -> Iterator[Sample]:
        deadline = time.monotonic() + self.timeout_s
        while True:
            s = self._next()
            if s is None:
                if time.monotonic() > deadline:
                    raise errors.NoDaemon(-1, f"no telemetry of {self.axis!r} for {self.timeout_s} s "
                                          f"after {self.received} samples", self.axis)
                time.sleep(0.0005)
                continue
            if self._last_seq is not None and s.seq > self._last_seq + 1:
                self.lost += s.seq - self._last_seq - 1
            self._last_seq = s.seq
            self.received += 1
            deadline = time.monotonic() + self.timeout_s
            yield s

    def take(self, n: int) -> list[Sample]:
        """The next ``n`` samples."""
        out = []
        for s in self:
            out.append(s)
            if len(out) == n:
                break
        return out

    def close(self) -> None:
        self._close()

    def __enter__(self) -> Watch:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def _stream_of(s: wire.StreamStatus) -> dict[str, Any]:
    return {
        "state": wire.STREAM_STATES.get(s.state, "unknown"), "received": s.received, "applied": s.applied,
        "late": s.late, "lost": s.lost, "out_of_order": s.out_of_order, "out_of_range": s.out_of_range,
        "held": s.held, "mse": wire.finite_or_none(s.mse),
        "max_error": s.max_error if s.error_ticks > 0 else None, "error_ticks": s.error_ticks,
        "task_space": {"mse_x": s.task_mse_x, "mse_y": s.task_mse_y, "samples": s.task_samples}
        if s.task_samples > 0 else None,
    }


@dataclass(frozen=True)
class Followed:
    """What ``follow()`` sent: samples per axis, and the stream's start."""

    samples: int
    start_ns: int
    sent: dict[str, list[int]]


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


class SharedMemoryClient:
    """The daemon over iceoryx2 (the daemon's user, or one's own daemon)."""

    def __init__(self, prefix: str) -> None:
        import iceoryx2 as iox2

        self._iox2 = iox2
        iox2.set_log_level(iox2.LogLevel.Error)
        self.prefix = prefix
        self.node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(f"fractune-py-{os.getpid()}-{id(self)}"))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        name = f"{prefix}/control"
        try:
            self._control = (
                self.node.service_builder(iox2.ServiceName.new(name))
                .request_response(wire.Request, wire.Response)
                .open_or_create()
            )
        except Exception as e:  # iceoryx2 raises its own error types
            raise self._wire_error(name, e) from e
        self._client = self._control.client_builder().create()

    def _wire_error(self, name: str, e: Exception) -> errors.FractuneError:
        if "Incompatible" in repr(e) or "Incompatible" in str(type(e)):
            return errors.WireMismatch(
                -1, f"`{name}` speaks another wire than this client's version {wire.WIRE_VERSION}: "
                f"the daemon and this client are of different fractune releases ({e!r})")
        return errors.FractuneError(-1, f"`{name}`: {e!r}")

    def call(self, request: wire.Request, timeout_s: float = 3.0) -> wire.Response:
        """One request, resent until a reply comes (the daemon may be starting)."""
        deadline = time.monotonic() + timeout_s
        while True:
            pending = self._client.send_copy(request)
            round_end = time.monotonic() + 0.2
            while time.monotonic() < round_end:
                reply = pending.receive()
                if reply is not None:
                    r = wire.Response.from_buffer_copy(reply.payload().contents)
                    reply.delete()
                    pending.delete()
                    return r
                time.sleep(0.001)
            pending.delete()
            if time.monotonic() > deadline:
                raise errors.NoDaemon(-1, f"no reply from a daemon under prefix {self.prefix!r} "
                                      f"within {timeout_s:.1f} s: is it running?", wire.unpack(request.axis))

    def request(self, kind: str, axis: str = "", value: float = 0.0, method: str = "default",
                wc: float | None = None, pm: float | None = None,
                amplitude: float | None = None) -> wire.Response:
        if method not in wire.METHODS:
            raise errors.Invalid(wire.CODES["invalid"], f"method {method!r} is none of {sorted(wire.METHODS)}", axis)
        r = wire.Request(
            kind=wire.KINDS[kind], method=wire.METHODS[method],
            axis=wire.pack_name(axis) if axis else (ctypes.c_uint8 * wire.NAME_LEN)(),
            value=value, wc_rad_s=_nan(wc), pm_deg=_nan(pm), amplitude=_nan(amplitude),
        )
        reply = self.call(r)
        if reply.code != wire.CODES["ok"]:
            raise errors.from_code(reply.code, wire.unpack(reply.message), axis)
        return reply

    def _status(self, kind: str, axis: str, value: float = 0.0) -> AxisStatus:
        return AxisStatus.from_response(axis, self.request(kind, axis, value))

    def axes(self) -> list[str]:
        return [n for n in wire.unpack(self.request("list").message).split(",") if n]

    def status(self, axis: str | None = None) -> list[AxisStatus]:
        return [self._status("status", a) for a in ([axis] if axis else self.axes())]

    def setpoint(self, axis: str, value: float) -> AxisStatus:
        if not math.isfinite(value):
            raise errors.Invalid(wire.CODES["invalid"], f"setpoint {value} is not finite", axis)
        return self._status("setpoint", axis, value)

    def abort(self, axis: str) -> AxisStatus:
        return self._status("abort", axis)

    def apply(self, axis: str, expect_stage: int | None = None) -> AxisStatus:
        return self._status("apply", axis, float(expect_stage or 0))

    def rollback(self, axis: str) -> AxisStatus:
        return self._status("rollback", axis)

    def rearm(self, axis: str) -> AxisStatus:
        return self._status("rearm", axis)

    def report(self, axis: str) -> dict[str, Any]:
        """The latest stage's ``report.json`` (with its directory as ``dir``)."""
        d = wire.unpack(self.request("report", axis).message)
        with open(os.path.join(d, "report.json"), encoding="utf-8") as f:
            v: dict[str, Any] = json.load(f)
        v["dir"] = d
        return v

    def tune(self, axis: str, method: str = "default", *, wc: float | None = None,
             pm: float | None = None, amplitude: float | None = None, wait: bool = False,
             timeout_s: float = 900.0, progress: Progress | None = None) -> TuneResult:
        iox2 = self._iox2
        events = (
            self.node.service_builder(iox2.ServiceName.new(f"{self.prefix}/{axis}/events"))
            .event()
            .open_or_create()
        )
        listener = events.listener_builder().create()  # before the request: no event is missed
        started = AxisStatus.from_response(
            axis, self.request("tune", axis, method=method, wc=wc, pm=pm, amplitude=amplitude))
        stage = started.stage_id
        woken: list[int] = []
        status = started
        t0 = time.monotonic()
        while wait:
            status = self.status(axis)[0]
            if progress is not None:
                progress(time.monotonic() - t0, status)
            if status.stage_id != stage or status.retune in ("idle", "staged", "failed"):
                for ev in listener.timed_wait(iox2.Duration.from_secs_f64(0.1)):
                    woken.append(ev.id.as_value)
                break
            if time.monotonic() - t0 > timeout_s:
                raise errors.Busy(wire.CODES["busy"], f"retune #{stage} still {status.retune} after {timeout_s} s", axis)
            for ev in listener.timed_wait(iox2.Duration.from_secs_f64(1.0)):
                woken.append(ev.id.as_value)
        if wait and (status.retune != "staged" or status.stage_id != stage):
            raise errors.Failed(wire.CODES["failed"], f"retune #{stage}: {status.message}", axis)
        return TuneResult(stage_id=stage, retune=status.retune, gate_passed=status.gate_passed,
                          staged_pm_deg=status.staged_pm_deg, staged_gm_db=status.staged_gm_db,
                          message=status.message, events=woken)

    def watch(self, axis: str, timeout_s: float = 5.0) -> Watch:
        iox2 = self._iox2
        name = f"{self.prefix}/{axis}/telemetry"
        try:
            service = (
                self.node.service_builder(iox2.ServiceName.new(name))
                .publish_subscribe(wire.Telemetry)
                .subscriber_max_buffer_size(wire.TELEMETRY_BUFFER)
                .history_size(0)
                .open_or_create()
            )
        except Exception as e:
            raise self._wire_error(name, e) from e
        sub = service.subscriber_builder().buffer_size(wire.TELEMETRY_BUFFER).create()

        def next_sample() -> Sample | None:
            s = sub.receive()
            if s is None:
                return None
            t = wire.Telemetry.from_buffer_copy(s.payload().contents)
            s.delete()
            return Sample(t.time_ns, t.seq, t.setpoint, t.measurement, t.output, t.error,
                          wire.MODES.get(t.mode, "unknown"), t.flags, t.tick)

        return Watch(next_sample, lambda: None, axis, timeout_s)

    def follow(self, trajectory: dict[str, list[float]], times: list[float], *, lead_s: float = 0.05,
               drop: Callable[[str, int], bool] | None = None,
               delay_s: Callable[[str, int], float] | None = None) -> Followed:
        """Streams a setpoint trajectory: ``trajectory[axis][k]`` is due
        ``times[k]`` seconds after one common start (so several axes start
        on the same tick), each sample published ``lead_s`` before it is due.
        ``drop(axis, k)`` and ``delay_s(axis, k)`` drop or hold back samples
        on purpose (the daemon counts them lost or late). Returns what was sent."""
        iox2 = self._iox2
        if not trajectory:
            raise errors.Invalid(wire.CODES["invalid"], "no axes to follow")
        n = len(times)
        if any(len(v) != n for v in trajectory.values()):
            raise errors.Invalid(wire.CODES["invalid"], "every axis needs one setpoint per time")
        if any(b < a for a, b in zip(times, times[1:])) or (times and times[0] < 0):
            raise errors.Invalid(wire.CODES["invalid"], "times must be non-negative and non-decreasing")
        publishers = {}
        for axis in trajectory:
            self.request("status", axis)
            name = f"{self.prefix}/{axis}/setpoints"
            try:
                service = (
                    self.node.service_builder(iox2.ServiceName.new(name))
                    .publish_subscribe(wire.SetpointSample)
                    .subscriber_max_buffer_size(wire.SETPOINT_BUFFER)
                    .history_size(0)
                    .max_publishers(wire.SETPOINT_PUBLISHERS)
                    .open_or_create()
                )
            except Exception as e:
                raise self._wire_error(name, e) from e
            publishers[axis] = (service, service.publisher_builder().create())
        start = time.monotonic_ns() + int(max(lead_s, 0.02) * 1e9)
        # (publish time, axis, k): a delayed sample goes out later than its turn.
        plan = []
        sent: dict[str, list[int]] = {a: [] for a in trajectory}
        for k, t in enumerate(times):
            due = start + int(round(t * 1e9))
            for axis in trajectory:
                if drop is not None and drop(axis, k):
                    continue
                extra = delay_s(axis, k) if delay_s is not None else 0.0
                plan.append((due - int(lead_s * 1e9) + int(extra * 1e9), axis, k, due))
        plan.sort(key=lambda p: p[0])
        for at, axis, k, due in plan:
            wait = (at - time.monotonic_ns()) / 1e9
            if wait > 0:
                time.sleep(wait)
            sample = wire.SetpointSample(time_ns=due, seq=k + 1, value=float(trajectory[axis][k]))
            publishers[axis][1].send_copy(sample)
            sent[axis].append(k)
        return Followed(samples=n, start_ns=start, sent=sent)


class GatewayClient:
    """The system service through its socket (``fractune gateway``): each
    call is one ``fractune ctl … --json`` run by the gateway as the daemon's
    user."""

    def __init__(self, path: str = DEFAULT_SOCKET) -> None:
        self.path = path

    def _connect(self, args: list[str]) -> _socket.socket:
        s = _socket.socket(_socket.AF_UNIX, _socket.SOCK_STREAM)
        try:
            s.connect(self.path)
        except PermissionError as e:
            s.close()
            raise errors.AccessDenied(
                -1, f"{self.path}: permission denied: only members of the group `fractune` may talk "
                "to the daemon (an administrator lets you in: `sudo usermod -aG fractune USER`)") from e
        except (FileNotFoundError, ConnectionRefusedError) as e:
            s.close()
            raise errors.NoDaemon(-1, f"{self.path}: nothing listens there: is the service running?") from e
        s.sendall((json.dumps({"fractune_gateway": GATEWAY_VERSION, "args": args}) + "\n").encode())
        return s

    def _lines(self, s: _socket.socket) -> Iterator[dict[str, Any]]:
        for raw in s.makefile("rb"):
            yield json.loads(raw)

    def run(self, args: list[str], axis: str = "") -> list[str]:
        """The stdout lines of ``ctl ARGS``; a non-zero exit raises the typed error."""
        out: list[str] = []
        err: list[str] = []
        with self._connect(args) as s:
            for v in self._lines(s):
                if "out" in v:
                    out.append(v["out"])
                elif "err" in v:
                    err.append(v["err"])
                elif "exit" in v:
                    if v["exit"] == 0:
                        return out
                    raise _ctl_error(" ".join(err), axis)
        raise errors.FractuneError(-1, f"{self.path}: the gateway closed the connection before its exit status", axis)

    def _json(self, args: list[str], axis: str = "") -> dict[str, Any]:
        v: dict[str, Any] = json.loads("\n".join(self.run([*args, "--json"], axis)))
        return v

    def status(self, axis: str | None = None) -> list[AxisStatus]:
        v = self._json(["status", *([axis] if axis else [])], axis or "")
        return [AxisStatus.from_json(a) for a in v["axes"]]

    def setpoint(self, axis: str, value: float) -> AxisStatus:
        return AxisStatus.from_json(self._json(["setpoint", axis, repr(float(value))], axis))

    def abort(self, axis: str) -> AxisStatus:
        return AxisStatus.from_json(self._json(["abort", axis], axis))

    def apply(self, axis: str, expect_stage: int | None = None) -> AxisStatus:
        return AxisStatus.from_json(self._json(["apply", axis], axis))

    def rollback(self, axis: str) -> AxisStatus:
        return AxisStatus.from_json(self._json(["rollback", axis], axis))

    def rearm(self, axis: str) -> AxisStatus:
        return AxisStatus.from_json(self._json(["rearm", axis], axis))

    def report(self, axis: str) -> dict[str, Any]:
        return self._json(["report", axis], axis)

    def tune(self, axis: str, method: str = "default", *, wc: float | None = None,
             pm: float | None = None, amplitude: float | None = None, wait: bool = False,
             timeout_s: float = 900.0, progress: Progress | None = None) -> TuneResult:
        args = ["tune", axis]
        if method != "default":
            args += ["--method", method]
        for flag, x in (("--wc", wc), ("--pm", pm), ("--amplitude", amplitude)):
            if x is not None:
                args += [flag, repr(float(x))]
        if wait:
            args += ["--wait", "--timeout", repr(float(timeout_s))]
        v = self._json(args, axis)
        return TuneResult(stage_id=v["stage_id"], retune=v["retune"], gate_passed=v["gate_passed"],
                          staged_pm_deg=v["staged_pm_deg"], staged_gm_db=v["staged_gm_db"],
                          message=v.get("message", ""))

    def watch(self, axis: str, timeout_s: float = 5.0) -> Watch:
        s = self._connect(["watch", axis, "--json", "--timeout", repr(float(timeout_s))])
        lines = self._lines(s)

        def next_sample() -> Sample | None:
            for v in lines:
                if "out" in v:
                    t = json.loads(v["out"])
                    return Sample(t["time_ns"], t["seq"], t["setpoint"], t["measurement"], t["output"],
                                  t["error"], wire.MODES.get(t["mode"], "unknown"), t["flags"], t["tick"])
                if "exit" in v:
                    raise errors.NoDaemon(-1, f"telemetry of {axis!r} ended (ctl exit {v['exit']})", axis)
            raise errors.NoDaemon(-1, f"telemetry of {axis!r}: the gateway closed the connection", axis)

        return Watch(next_sample, s.close, axis, timeout_s)


def _ctl_error(text: str, axis: str) -> errors.FractuneError:
    """The typed error of ``ctl``'s one-line ``error: MESSAGE (code-name, axis A)``."""
    msg = text.strip().removeprefix("error: ")
    if msg.endswith(")") and "(" in msg:
        head, _, tail = msg.rpartition(" (")
        name = tail.rstrip(")").split(",")[0].strip()
        if name in errors.BY_NAME:
            return errors.BY_NAME[name](wire.CODES[name], head, axis)
    return errors.FractuneError(-1, msg, axis)


def prefix_of(config: str) -> str:
    """The IPC prefix a daemon config names (``[daemon] ipc_prefix``; default ``fractune``)."""
    with open(config, "rb") as f:
        return str(tomllib.load(f).get("daemon", {}).get("ipc_prefix", "fractune"))


def connect(prefix: str | None = None, config: str | None = None, socket: str | None = None) -> Client:
    """A client the way ``fractune ctl`` chooses: ``socket`` → the gateway;
    ``prefix`` or ``config`` → iceoryx2; otherwise the system service's socket
    when it exists, else iceoryx2 under the prefix ``fractune``."""
    if socket is not None:
        return GatewayClient(socket)
    if prefix is None and config is not None:
        prefix = prefix_of(config)
    if prefix is None:
        if os.path.lexists(DEFAULT_SOCKET):
            return GatewayClient(DEFAULT_SOCKET)
        prefix = "fractune"
    return SharedMemoryClient(prefix)
