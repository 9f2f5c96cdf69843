"""Third-party observer of a CiA 402 master with python-can.

Usage: can_observe.py IFACE NODE SECONDS

Listens on IFACE for SECONDS and prints one JSON object: the SYNC count,
the RPDO1 (0x200 + NODE) and TPDO1 (0x180 + NODE) counts, the last RPDO's
controlword and target, the last TPDO's statusword and actual value, and
whether every RPDO and TPDO had the 4 bytes of the cyclic synchronous torque
mapping (CiA 402: controlword UNSIGNED16 + target torque 0x6071 INTEGER16;
statusword + torque actual 0x6077 INTEGER16).
"""

import json
import struct
import sys
import time

import can


def main():
    iface, node, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    bus = can.Bus(interface="socketcan", channel=iface)
    seen = {"sync": 0, "rpdo": 0, "tpdo": 0, "bad_length": 0, "heartbeat": 0}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = bus.recv(timeout=0.1)
        if m is None or m.is_error_frame:
            continue
        if m.arbitration_id == 0x080 and m.dlc == 0:
            seen["sync"] += 1
        elif m.arbitration_id == 0x200 + node:
            seen["rpdo"] += 1
            if m.dlc != 4:
                seen["bad_length"] += 1
                continue
            cw, target = struct.unpack("<Hh", bytes(m.data))
            seen["controlword"] = cw
            seen["target"] = target
        elif m.arbitration_id == 0x180 + node:
            seen["tpdo"] += 1
            if m.dlc != 4:
                seen["bad_length"] += 1
                continue
            sw, actual = struct.unpack("<Hh", bytes(m.data))
            seen["statusword"] = sw
            seen["actual"] = actual
        elif m.arbitration_id == 0x700 + node:
            seen["heartbeat"] += 1
    bus.shutdown()
    print(json.dumps(seen))


if __name__ == "__main__":
    main()
