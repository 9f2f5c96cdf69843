"""A CiA 402 drive built on a third-party CANopen stack, for the vcan suite.

Usage: canopen_node.py IFACE NODE SECONDS REPORT [--mode torque|position|velocity]
       [--mapping predefined|standard] [--eds FILE] [--fault START:DURATION]
       [--stop-heartbeat AT] [--signal-node N]

NODE may be several ids (`21,22,23`), with one --mode and --eds for all or
one each (comma-separated): several nodes in one process on one network
(one `import canopen`: in an emulated guest that alone takes seconds), and
REPORT then holds one report per node id. SIGUSR1 stops the heartbeat of
--signal-node (default: every node) at once, its PDOs go on, as
--stop-heartbeat does at AT seconds; SIGTERM ends it early, with the report.

The Python `canopen` package's LocalNode (its object dictionary, SDO server
and NMT slave with the heartbeat producer), driven by python-can on IFACE.
Its object dictionary is built here, or with `--eds FILE` read by
python-canopen from that EDS (CiA 306): the same file the master checks its
configuration against, written by neither. What a CiA 402 node adds is
written here from the CiA 301 / CiA 402 texts, not from fractune's master:

- PDO parameters 0x1400/0x1600 (RPDO1) and 0x1800/0x1A00 (TPDO1): the
  mapping may change only while the PDO is invalid (COB-ID bit 31) and its
  count is 0 (else abort 0x08000022), only with objects the dictionary
  marks mappable, at their sizes (0x06040041), at most 64 bits (0x06040042)
  and at most as many entries as the mapping record has (0x06090030).
  `predefined` boots with the CiA 402 predefined mapping (controlword /
  statusword only), `standard` with the mapping of its mode already in place.
- 0x6060 accepts only a mode 0x6502 (supported drive modes) lists
  (abort 0x06090030).
- RPDO1 as mapped (a wrong length: EMCY 0x8210 shorter, 0x8220 longer, not
  processed), TPDO1 as mapped on every SYNC (transmission types 1-240).
- The CiA 402 power state machine (CiA 402 figure 10, table 7 commands);
  a fault stays until a rising edge of controlword bit 7 once its cause is
  gone (an injected fault: EMCY 0x2310).
- The master heartbeat consumer 0x1016:1 with 0x6007 = 1: a lost master
  heartbeat in operation enabled is a fault (EMCY 0x8130).
- A motor and the drive's own loops, as a drive in each cyclic synchronous
  mode closes them: the velocity answers the torque as 0.55 / (T s + 1)
  (T = --motor-tau, 0.15 s: the e2e tests' servo4 with its integrator, the
  position; 0.6 s: the relay paper's servo); in velocity mode a PI velocity
  loop whose zero cancels that pole (the velocity follows its target as
  1 / (T s + 1)); in position mode a P position loop around it (gain
  1 / (4 T): critically damped); in torque mode the target torque
  is the torque. Position 0x6064, velocity 0x606C and torque 0x6077 are the
  motor's own (10^-3 for the 16-bit torque objects, 10^-4 otherwise),
  whatever the mode.

After SECONDS it writes REPORT (JSON): the mapping it ended with, the master
heartbeat gaps (ms), fault resets received, EMCY codes sent, RPDO length
errors, RPDOs, SYNCs and TPDOs seen, the last statusword, and the motor's
final position, velocity and torque.
"""

import argparse
import json
import logging
import signal
import socket
import struct
import sys
import threading
import time

import canopen
from canopen import objectdictionary as od
from canopen.sdo import SdoAbortedError

U8, U16, U32 = od.UNSIGNED8, od.UNSIGNED16, od.UNSIGNED32
I8, I16, I32 = od.INTEGER8, od.INTEGER16, od.INTEGER32

# CiA 402 objects a cyclic synchronous drive exchanges, with their types.
CONTROLWORD, STATUSWORD = 0x6040, 0x6041
OBJECTS = {
    CONTROLWORD: ("Controlword", U16, 16),
    STATUSWORD: ("Statusword", U16, 16),
    0x6060: ("Modes of operation", I8, 8),
    0x6061: ("Modes of operation display", I8, 8),
    0x6007: ("Abort connection option code", I16, 16),
    0x607A: ("Target position", I32, 32),
    0x60FF: ("Target velocity", I32, 32),
    0x6071: ("Target torque", I16, 16),
    0x6064: ("Position actual value", I32, 32),
    0x606C: ("Velocity actual value", I32, 32),
    0x6077: ("Torque actual value", I16, 16),
}
RECEIVE = {CONTROLWORD, 0x607A, 0x60FF, 0x6071}
TRANSMIT = {STATUSWORD, 0x6064, 0x606C, 0x6077}
MODES = {"position": (8, 0x607A, 0x6064), "velocity": (9, 0x60FF, 0x606C),
         "torque": (10, 0x6071, 0x6077)}
SIGNED = {I8, I16, I32}
BITS = {I8: 8, U8: 8, I16: 16, U16: 16, I32: 32, U32: 32}
# 0x6502 bits of the cyclic synchronous modes (CiA 402 §6.2.4).
SUPPORTED_BIT = {8: 7, 9: 8, 10: 9}

# The drive's own loops (see the module text); --motor-tau sets MOTOR_T.
MOTOR_GAIN, MOTOR_T = 0.55, 0.15


def var(name, index, sub, dtype, default, access="rw"):
    v = od.ODVariable(name, index, sub)
    v.data_type = dtype
    v.access_type = access
    v.default = default
    return v


def dictionary(node_id, mode, mapping):
    d = canopen.ObjectDictionary()
    d.add_object(var("Device type", 0x1000, 0, U32, 0x00020192, "ro"))
    d.add_object(var("Error register", 0x1001, 0, U8, 0, "ro"))
    hb = od.ODRecord("Consumer heartbeat time", 0x1016)
    hb.add_member(var("Number of entries", 0x1016, 0, U8, 1, "ro"))
    hb.add_member(var("Consumer heartbeat time 1", 0x1016, 1, U32, 0))
    d.add_object(hb)
    d.add_object(var("Producer heartbeat time", 0x1017, 0, U16, 0))
    _, target, actual = MODES[mode]
    standard = mapping == "standard"
    for comm, mp, cob, first, second in (
        (0x1400, 0x1600, 0x200 + node_id, CONTROLWORD, target),
        (0x1800, 0x1A00, 0x180 + node_id, STATUSWORD, actual),
    ):
        c = od.ODRecord("PDO communication parameter", comm)
        c.add_member(var("Highest sub-index", comm, 0, U8, 2, "ro"))
        c.add_member(var("COB-ID", comm, 1, U32, cob))
        c.add_member(var("Transmission type", comm, 2, U8, 1 if standard else 255))
        d.add_object(c)
        m = od.ODRecord("PDO mapping parameter", mp)
        m.add_member(var("Number of mapped objects", mp, 0, U8, 2 if standard else 1))
        entries = [first, second] if standard else [first]
        for k in range(1, 9):
            obj = entries[k - 1] if k <= len(entries) else None
            value = (obj << 16) | OBJECTS[obj][2] if obj else 0
            m.add_member(var(f"Mapped object {k}", mp, k, U32, value))
        d.add_object(m)
    for index, (name, dtype, _) in OBJECTS.items():
        v = var(name, index, 0, dtype, 0)
        v.pdo_mappable = index in RECEIVE | TRANSMIT
        d.add_object(v)
    # Every cyclic synchronous mode (CiA 402 0x6502 bits 7-9).
    d.add_object(var("Supported drive modes", 0x6502, 0, U32, 0x380, "ro"))
    return d


class Drive:
    """The CiA 402 side of the node, on top of the LocalNode."""

    def __init__(self, args, network, node_id, mode, eds):
        self.args = args
        self.id = node_id
        self.network = network
        source = eds or dictionary(node_id, mode, args.mapping)
        self.node = canopen.LocalNode(node_id, source)
        self.od = self.node.object_dictionary
        self.memo = {}
        self.node.add_write_callback(self.on_write)
        self.network.add_node(self.node)
        self.lock = threading.Lock()
        self.state = "switch on disabled"
        self.last_cw = 0
        self.command = 0.0
        self.mode = MODES[mode][0]
        self.p, self.v, self.torque, self.v_integral = 0.0, 0.0, 0.0, 0.0
        self.syncs = 0
        self.bus_time = 0.0
        self.fault_cause = False
        self.master_seen = None
        self.master_times = []
        self.resets = 0
        self.emcy = []
        self.length_errors = 0
        self.length_error_sent = False
        self.rpdos = 0
        self.tpdos = 0
        self.start = time.monotonic()

    # -- object dictionary ----------------------------------------------
    def raw(self, index, sub=0):
        """A value as stored, memoised: on_write keeps the memo true (a
        python-canopen read costs more than an emulated guest can spare at
        every SYNC for several nodes)."""
        key = (index, sub)
        v = self.memo.get(key)
        if v is None:
            v = self.var(index, sub).decode_raw(self.node.get_data(index, sub))
            self.memo[key] = v
        return v

    def var(self, index, sub):
        o = self.od[index]
        return o if isinstance(o, od.ODVariable) else o[sub]

    def pdo(self, comm, mp):
        cob = self.raw(comm, 1)
        count = self.raw(mp, 0)
        entries = [self.raw(mp, k) for k in range(1, count + 1)]
        return cob, self.raw(comm, 2), entries

    def size(self, index):
        """The object's length in bits, from the dictionary (None: no such object)."""
        if index not in self.od:
            return None
        o = self.od[index]
        return BITS.get(o.data_type) if isinstance(o, od.ODVariable) else None

    def mappable(self, entry, allowed):
        obj, size = entry >> 16, entry & 0xFF
        if obj not in allowed or (entry >> 8) & 0xFF or self.size(obj) != size:
            return False
        return self.od[obj].pdo_mappable

    def max_entries(self, mp):
        """How many objects the mapping record holds (its highest sub-index)."""
        return max(k for k in self.od[mp].subindices if k > 0)

    def signed(self, index):
        return self.od[index].data_type in SIGNED

    def on_write(self, index, subindex, data, **_):
        """A download: refused by check_write (an abort), or stored."""
        self.check_write(index, subindex, data)
        self.memo[(index, subindex)] = self.var(index, subindex).decode_raw(data)

    def check_write(self, index, subindex, data):
        """CiA 301 §7.4.8: when and what a PDO mapping may become."""
        if index == 0x6060:
            code = struct.unpack("<b", data[:1])[0]
            if 0x6502 in self.od and code in SUPPORTED_BIT:
                if not self.raw(0x6502) >> SUPPORTED_BIT[code] & 1:
                    raise SdoAbortedError(0x06090030)
            if code in SUPPORTED_BIT:
                self.mode = code
            return
        for comm, mp, allowed in ((0x1400, 0x1600, RECEIVE), (0x1800, 0x1A00, TRANSMIT)):
            valid = not (self.raw(comm, 1) & 0x80000000)
            if index == comm and subindex == 1:
                new = struct.unpack("<I", data)[0]
                if valid and not new & 0x80000000 and (new ^ self.raw(comm, 1)) & 0x1FFFFFFF:
                    raise SdoAbortedError(0x08000022)
            if index != mp:
                continue
            if valid:
                raise SdoAbortedError(0x08000022)
            if subindex == 0:
                n = data[0]
                if n > self.max_entries(mp):
                    raise SdoAbortedError(0x06090030)
                bits = 0
                for k in range(1, n + 1):
                    entry = self.raw(mp, k)
                    if not self.mappable(entry, allowed):
                        raise SdoAbortedError(0x06040041)
                    bits += entry & 0xFF
                if bits > 64:
                    raise SdoAbortedError(0x06040042)
            else:
                if self.raw(mp, 0) != 0:
                    raise SdoAbortedError(0x08000022)
                if not self.mappable(struct.unpack("<I", data)[0], allowed):
                    raise SdoAbortedError(0x06040041)

    # -- CiA 402 power state machine (drive side) ------------------------
    STATUS = {
        "not ready": 0x0000, "switch on disabled": 0x0040, "ready": 0x0021,
        "switched on": 0x0023, "operation enabled": 0x0027, "quick stop": 0x0007,
        "fault": 0x0008,
    }

    def statusword(self):
        return self.STATUS[self.state] | 0x0200  # remote

    def on_controlword(self, cw):
        rising_reset = cw & 0x80 and not self.last_cw & 0x80
        self.last_cw = cw
        if self.state == "fault":
            if rising_reset:
                self.resets += 1
                if not self.fault_cause:
                    self.state = "switch on disabled"
                    self.node.emcy.reset()
            return
        ev, qs, so, eo = cw & 0x2, cw & 0x4, cw & 0x1, cw & 0x8
        if not ev:
            self.state = "switch on disabled"
        elif not qs:
            self.state = "quick stop" if self.state == "operation enabled" else "switch on disabled"
        elif self.state == "switch on disabled":
            self.state = "ready" if not so else self.state
        elif not so:
            self.state = "ready"
        elif self.state == "ready":
            self.state = "switched on"
        elif self.state in ("switched on", "operation enabled"):
            self.state = "operation enabled" if eo else "switched on"

    def fault(self, code):
        if self.state != "fault":
            self.state = "fault"
            self.emcy.append(code)
            self.node.emcy.send(code, 0x01)

    # -- process data -----------------------------------------------------
    def unit(self, index):
        return 1e-3 if self.size(index) == 16 else 1e-4

    def actual(self, index):
        """The motor's own value behind an actual-value object."""
        return {0x6064: self.p, 0x606C: self.v, 0x6077: self.torque}.get(index, 0.0)

    def advance(self, dt, enabled):
        """The motor and the drive's loops over dt (1 ms steps)."""
        steps = max(1, round(dt / 0.001))
        h = dt / steps
        for _ in range(steps):
            if not enabled:
                self.torque, self.v_integral = 0.0, 0.0
            elif self.mode == 10:
                self.torque = self.command
            else:
                tau = self.args.motor_tau
                target = self.command if self.mode == 9 else (self.command - self.p) / (4 * tau)
                e = target - self.v
                self.v_integral += h * e
                self.torque = (e + self.v_integral / tau) / MOTOR_GAIN
            self.v += h * (MOTOR_GAIN * self.torque - self.v) / self.args.motor_tau
            self.p += h * self.v

    def on_rpdo(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL":
            return
        cob, _, entries = self.pdo(0x1400, 0x1600)
        if cob & 0x80000000 or can_id != cob & 0x7FF:
            return
        need = sum((e & 0xFF) // 8 for e in entries)
        if len(data) != need:
            self.length_errors += 1
            if not self.length_error_sent:
                self.length_error_sent = True
                code = 0x8210 if len(data) < need else 0x8220
                self.emcy.append(code)
                self.node.emcy.send(code, 0x11)
            return
        self.length_error_sent = False
        self.rpdos += 1
        at = 0
        with self.lock:
            for e in entries:
                obj, n = e >> 16, (e & 0xFF) // 8
                raw = int.from_bytes(data[at:at + n], "little", signed=self.signed(obj))
                at += n
                if obj == CONTROLWORD:
                    self.on_controlword(raw)
                elif obj == {8: 0x607A, 9: 0x60FF, 10: 0x6071}.get(self.mode):
                    self.command = raw * self.unit(obj)

    def on_sync(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL":
            return
        self.syncs += 1
        self.bus_time = max(self.bus_time, timestamp)
        cob, kind, entries = self.pdo(0x1800, 0x1A00)
        if cob & 0x80000000 or not 1 <= kind <= 240:
            return
        out = b""
        with self.lock:
            for e in entries:
                obj, n = e >> 16, (e & 0xFF) // 8
                if obj == STATUSWORD:
                    v = self.statusword()
                else:
                    lo, hi = -(1 << (8 * n - 1)), (1 << (8 * n - 1)) - 1
                    v = max(lo, min(hi, round(self.actual(obj) / self.unit(obj))))
                out += v.to_bytes(n, "little", signed=self.signed(obj))
        self.tpdos += 1
        self.network.send_message(cob & 0x7FF, out)

    def master_lost(self, now, limit):
        """No master heartbeat for `limit` of bus time: the kernel stamps of
        the frames this process has handled (the SYNCs go on while only the
        heartbeat stops), so a process running behind its queue in an
        emulated guest is not a master gone; five limits of wall time
        without one (the whole master gone, no SYNC either) is a loss too."""
        stamps = self.master_times
        if stamps and self.bus_time - stamps[-1] > limit:
            return True
        return now - self.master_seen > 5 * limit

    def on_master_heartbeat(self, can_id, data, timestamp):
        self.master_seen = time.monotonic()
        # The kernel's receive timestamp: the gap the bus saw, not when this
        # process got round to it.
        self.master_times.append(timestamp)

    # -- time --------------------------------------------------------------
    def begin(self):
        self.network.subscribe(0x200 + self.id, self.on_rpdo)
        self.network.subscribe(0x080, self.on_sync)
        self.network.send_message(0x700 + self.id, [0])  # boot-up
        self.node.nmt.state = "PRE-OPERATIONAL"
        self.consumer_id = None
        self.fault_window = ([float(x) for x in self.args.fault.split(":")]
                             if self.args.fault else None)
        self.heartbeat_stopped = False

    def step(self, now, dt, stop_heartbeat):
        t = now - self.start
        fault = self.fault_window
        with self.lock:
            self.advance(dt, self.state == "operation enabled")
            cause = fault is not None and fault[0] <= t < fault[0] + fault[1]
            self.fault_cause = cause
            if cause:
                self.fault(0x2310)
            consumer = self.raw(0x1016, 1) if 0x1016 in self.od else 0
            if consumer and (consumer >> 16) != self.consumer_id:
                self.consumer_id = consumer >> 16
                self.network.subscribe(0x700 + self.consumer_id, self.on_master_heartbeat)
                self.master_seen = now
            limit = (consumer & 0xFFFF) / 1000.0
            abort = self.raw(0x6007) if 0x6007 in self.od else 0
            if (limit and abort == 1 and self.state == "operation enabled"
                    and self.master_seen and self.master_lost(now, limit)):
                if self.state != "fault":
                    stamps = self.master_times
                    print(f"canopen_node {self.id}: master heartbeat lost: "
                          f"{len(stamps)} seen, the last {self.bus_time - stamps[-1] if stamps else None} s "
                          f"of bus time and {now - self.master_seen:.3f} s ago, limit {limit} s",
                          file=sys.stderr, flush=True)
                self.fault(0x8130)
        at = self.args.stop_heartbeat
        if (stop_heartbeat or (at is not None and t >= at)) and not self.heartbeat_stopped:
            self.heartbeat_stopped = True
            self.node.nmt.stop_heartbeat()

    def report(self):
        gaps = [1e3 * (b - a) for a, b in zip(self.master_times, self.master_times[1:])]
        return {
            "rpdo_mapping": self.pdo(0x1400, 0x1600)[2],
            "tpdo_mapping": self.pdo(0x1800, 0x1A00)[2],
            "rpdo_transmission": self.raw(0x1400, 2),
            "tpdo_transmission": self.raw(0x1800, 2),
            "master_heartbeat_gaps_ms": gaps,
            "resets": self.resets,
            "emcy": self.emcy,
            "length_errors": self.length_errors,
            "rpdos": self.rpdos,
            "tpdos": self.tpdos,
            "statusword": self.statusword(),
            "mode": self.raw(0x6060),
            "syncs": self.syncs,
            "position": self.p,
            "velocity": self.v,
            "torque": self.torque,
        }


def run(args):
    """Every node of NODE on one network, stepped together."""
    # python-canopen logs a callback's exception and goes on: show it.
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    ids = [int(n) for n in args.node.split(",")]
    modes = args.mode.split(",")
    eds = args.eds.split(",") if args.eds else [None]
    if len(modes) == 1:
        modes *= len(ids)
    if len(eds) == 1:
        eds *= len(ids)
    if not len(ids) == len(modes) == len(eds) or any(m not in MODES for m in modes):
        raise SystemExit("canopen_node.py: one --mode (and --eds) for all nodes or one each")
    network = canopen.Network()
    # The kernel passes only what these nodes answer to (NMT, SYNC, their
    # RPDOs and SDO requests, every heartbeat for the master's): the other
    # nodes' TPDOs and SDO replies never reach this process.
    wanted = [0x000, 0x080] + [base + n for n in ids for base in (0x200, 0x600)]
    filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in wanted]
    filters.append({"can_id": 0x700, "can_mask": 0x780, "extended": False})
    network.connect(interface="socketcan", channel=args.iface, can_filters=filters)
    # A receive queue for seconds of traffic: an emulated guest may stall this
    # process that long, and a full socket drops frames (a master heartbeat
    # among them) without a word.
    # SO_RCVBUFFORCE (root, as in the vcan guest) passes net.core.rmem_max.
    sock = network.bus.socket
    try:
        sock.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 8 << 20)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    drives = [Drive(args, network, n, m, e) for n, m, e in zip(ids, modes, eds)]
    for d in drives:
        d.begin()
    # SIGUSR1: the heartbeat of --signal-node (default: every node) stops
    # now, its PDOs go on; SIGTERM: end now, with the report.
    stop_now, ended = [], []
    signal.signal(signal.SIGUSR1, lambda *_: stop_now.append(True))
    signal.signal(signal.SIGTERM, lambda *_: ended.append(True))
    start = min(d.start for d in drives)
    last = time.monotonic()
    while time.monotonic() - start < args.seconds and not ended:
        # 10 ms steps (several nodes share an emulated guest's vCPUs); a late
        # wake-up is caught up (up to 0.2 s) so the motors keep wall time.
        time.sleep(0.01)
        now = time.monotonic()
        dt, last = min(now - last, 0.2), now
        for d in drives:
            d.step(now, dt, bool(stop_now) and args.signal_node in (None, d.id))
    reports = {str(d.id): d.report() for d in drives}
    with open(args.report, "w") as f:
        json.dump(reports[str(ids[0])] if len(ids) == 1 else reports, f)
    network.disconnect()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("iface")
    p.add_argument("node", help="a node id, or several: 21,22,23")
    p.add_argument("seconds", type=float)
    p.add_argument("report")
    p.add_argument("--mode", default="torque", help="torque|position|velocity, or one per node")
    p.add_argument("--mapping", default="predefined", choices=["predefined", "standard"])
    p.add_argument("--eds", help="build the object dictionary from this EDS (CiA 306)")
    p.add_argument("--fault")
    p.add_argument("--stop-heartbeat", type=float)
    p.add_argument("--signal-node", type=int, help="the node SIGUSR1 silences (default: all)")
    p.add_argument("--motor-tau", type=float, default=MOTOR_T,
                   help="the motor's time constant (s): 0.15 is servo4, 0.6 the relay paper's servo")
    run(p.parse_args())


if __name__ == "__main__":
    main()
