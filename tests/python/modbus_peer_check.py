"""Third-party check of `fractune sim-drive`'s Modbus map with pymodbus.

Usage: modbus_peer_check.py (--tcp HOST:PORT | --rtu PATH)

Reads the input registers (y, status, plant time), writes a command to the
holding registers and the enable coil, reads them back, provokes an
exception, and prints one JSON object with what it saw.
"""

import argparse
import json
import struct
import time

from pymodbus.client import ModbusSerialClient, ModbusTcpClient

UNIT = 1


def f32(words):
    return struct.unpack(">f", struct.pack(">HH", *words))[0]


def words_of(value):
    return list(struct.unpack(">HH", struct.pack(">f", value)))


def check(client):
    if not client.connect():
        raise SystemExit("cannot connect")
    first = client.read_input_registers(0, count=7, device_id=UNIT)
    assert not first.isError(), first
    r = first.registers
    seen = {
        "y0": f32(r[0:2]),
        "status0": r[2],
        "time0_ms": (r[3] << 16) | r[4],
    }
    assert not client.write_registers(0, words_of(0.5), device_id=UNIT).isError()
    assert not client.write_coil(0, True, device_id=UNIT).isError()
    seen["command"] = f32(client.read_holding_registers(0, count=2, device_id=UNIT).registers)
    seen["coil"] = bool(client.read_coils(0, count=1, device_id=UNIT).bits[0])
    time.sleep(0.3)
    later = client.read_input_registers(0, count=7, device_id=UNIT).registers
    seen["y1"] = f32(later[0:2])
    seen["status1"] = later[2]
    seen["time1_ms"] = (later[3] << 16) | later[4]
    seen["y1_i32"] = struct.unpack(">i", struct.pack(">HH", later[5], later[6]))[0] * 1e-4
    bad = client.read_input_registers(40, count=2, device_id=UNIT)
    seen["exception"] = bad.exception_code if bad.isError() else None
    # Power stage off again, command back to zero.
    client.write_coil(0, False, device_id=UNIT)
    client.write_registers(0, words_of(0.0), device_id=UNIT)
    client.close()
    return seen


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--tcp")
    p.add_argument("--rtu")
    a = p.parse_args()
    if a.tcp:
        host, port = a.tcp.rsplit(":", 1)
        client = ModbusTcpClient(host, port=int(port), timeout=2)
    else:
        client = ModbusSerialClient(a.rtu, baudrate=115200, timeout=2)
    print(json.dumps(check(client)))


if __name__ == "__main__":
    main()
