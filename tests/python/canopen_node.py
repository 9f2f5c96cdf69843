"""A CiA 402 drive built on a third-party CANopen stack, for the vcan suite.

Usage: canopen_node.py IFACE NODE SECONDS REPORT [--mode torque|position|velocity]
       [--mapping predefined|standard] [--fault START:DURATION] [--stop-heartbeat AT]

The Python `canopen` package's LocalNode (its object dictionary, SDO server
and NMT slave with the heartbeat producer), driven by python-can on IFACE.
What a CiA 402 node adds is written here from the CiA 301 / CiA 402 texts,
not from fractune's master:

- PDO parameters 0x1400/0x1600 (RPDO1) and 0x1800/0x1A00 (TPDO1): the
  mapping may change only while the PDO is invalid (COB-ID bit 31) and its
  count is 0 (else abort 0x08000022), only with mappable objects at their
  CiA 402 sizes (0x06040041), at most 64 bits (0x06040042). `predefined`
  boots with the CiA 402 predefined mapping (controlword / statusword only),
  `standard` with the mapping of its mode already in place.
- RPDO1 as mapped (a wrong length: EMCY 0x8210 shorter, 0x8220 longer, not
  processed), TPDO1 as mapped on every SYNC (transmission types 1-240).
- The CiA 402 power state machine (CiA 402 figure 10, table 7 commands);
  a fault stays until a rising edge of controlword bit 7 once its cause is
  gone (an injected fault: EMCY 0x2310).
- The master heartbeat consumer 0x1016:1 with 0x6007 = 1: a lost master
  heartbeat in operation enabled is a fault (EMCY 0x8130).
- A plant: 0.55 / (s (0.15 s + 1)) (the e2e tests' servo4), y as the actual
  value of the mode (10^-3 for the 16-bit torque objects, 10^-4 otherwise).

After SECONDS it writes REPORT (JSON): the mapping it ended with, the master
heartbeat gaps (ms), fault resets received, EMCY codes sent, RPDO length
errors, RPDOs and TPDOs seen, the last statusword.
"""

import argparse
import json
import struct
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
        d.add_object(var(name, index, 0, dtype, 0))
    return d


class Drive:
    """The CiA 402 side of the node, on top of the LocalNode."""

    def __init__(self, args):
        self.args = args
        self.network = canopen.Network()
        self.node = canopen.LocalNode(args.node, dictionary(args.node, args.mode, args.mapping))
        self.node.add_write_callback(self.on_write)
        self.network.add_node(self.node)
        self.lock = threading.Lock()
        self.state = "switch on disabled"
        self.last_cw = 0
        self.command = 0.0
        self.y, self.v = 0.0, 0.0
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
        o = self.node.object_dictionary[index]
        v = o if isinstance(o, od.ODVariable) else o[sub]
        return v.decode_raw(self.node.get_data(index, sub))

    def pdo(self, comm, mp):
        cob = self.raw(comm, 1)
        count = self.raw(mp, 0)
        entries = [self.raw(mp, k) for k in range(1, count + 1)]
        return cob, self.raw(comm, 2), entries

    def on_write(self, index, subindex, data, **_):
        """CiA 301 §7.4.8: when and what a PDO mapping may become."""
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
                if n > 8:
                    raise SdoAbortedError(0x06090030)
                bits = 0
                for k in range(1, n + 1):
                    entry = self.raw(mp, k)
                    obj, size = entry >> 16, entry & 0xFF
                    if obj not in allowed or OBJECTS[obj][2] != size:
                        raise SdoAbortedError(0x06040041)
                    bits += size
                if bits > 64:
                    raise SdoAbortedError(0x06040042)
            else:
                if self.raw(mp, 0) != 0:
                    raise SdoAbortedError(0x08000022)
                entry = struct.unpack("<I", data)[0]
                obj, size = entry >> 16, entry & 0xFF
                if obj not in allowed or OBJECTS[obj][2] != size or (entry >> 8) & 0xFF:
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
        return 1e-3 if OBJECTS[index][2] == 16 else 1e-4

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
                raw = int.from_bytes(data[at:at + n], "little", signed=OBJECTS[obj][1] in SIGNED)
                at += n
                if obj == CONTROLWORD:
                    self.on_controlword(raw)
                elif obj == MODES[self.args.mode][1]:
                    self.command = raw * self.unit(obj)

    def on_sync(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL":
            return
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
                    v = max(lo, min(hi, round(self.y / self.unit(obj))))
                out += v.to_bytes(n, "little", signed=OBJECTS[obj][1] in SIGNED)
        self.tpdos += 1
        self.network.send_message(cob & 0x7FF, out)

    def on_master_heartbeat(self, can_id, data, timestamp):
        self.master_seen = time.monotonic()
        # The kernel's receive timestamp: the gap the bus saw, not when this
        # process got round to it.
        self.master_times.append(timestamp)

    # -- time --------------------------------------------------------------
    def run(self):
        a = self.args
        self.network.connect(interface="socketcan", channel=a.iface)
        self.network.subscribe(0x200 + a.node, self.on_rpdo)
        self.network.subscribe(0x080, self.on_sync)
        self.network.send_message(0x700 + a.node, [0])  # boot-up
        self.node.nmt.state = "PRE-OPERATIONAL"
        consumer_id = None
        fault = [float(x) for x in a.fault.split(":")] if a.fault else None
        last = time.monotonic()
        stopped_heartbeat = False
        while time.monotonic() - self.start < a.seconds:
            time.sleep(0.001)
            now = time.monotonic()
            t = now - self.start
            dt, last = min(now - last, 0.01), now
            with self.lock:
                u = self.command if self.state == "operation enabled" else 0.0
                steps = max(1, int(dt / 0.0005))
                h = dt / steps
                for _ in range(steps):
                    self.v += h * (0.55 * u - self.v) / 0.15
                    self.y += h * self.v
                cause = fault is not None and fault[0] <= t < fault[0] + fault[1]
                self.fault_cause = cause
                if cause:
                    self.fault(0x2310)
                consumer = self.raw(0x1016, 1)
                if consumer and (consumer >> 16) != consumer_id:
                    consumer_id = consumer >> 16
                    self.network.subscribe(0x700 + consumer_id, self.on_master_heartbeat)
                    self.master_seen = now
                limit = (consumer & 0xFFFF) / 1000.0
                if (limit and self.raw(0x6007) == 1 and self.state == "operation enabled"
                        and self.master_seen and now - self.master_seen > limit):
                    self.fault(0x8130)
            if a.stop_heartbeat is not None and t >= a.stop_heartbeat and not stopped_heartbeat:
                stopped_heartbeat = True
                self.node.nmt.stop_heartbeat()
        gaps = [1e3 * (b - a_) for a_, b in zip(self.master_times, self.master_times[1:])]
        report = {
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
        }
        with open(a.report, "w") as f:
            json.dump(report, f)
        self.network.disconnect()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("iface")
    p.add_argument("node", type=int)
    p.add_argument("seconds", type=float)
    p.add_argument("report")
    p.add_argument("--mode", default="torque", choices=sorted(MODES))
    p.add_argument("--mapping", default="predefined", choices=["predefined", "standard"])
    p.add_argument("--fault")
    p.add_argument("--stop-heartbeat", type=float)
    Drive(p.parse_args()).run()


if __name__ == "__main__":
    main()
