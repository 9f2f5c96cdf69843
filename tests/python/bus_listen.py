"""A third-party listener on a CAN bus with several CiA 402 nodes.

Usage: bus_listen.py IFACE SECONDS NODE [NODE ...]

Listens on IFACE for SECONDS (python-can, kernel receive timestamps) and
prints one JSON object: the SYNC count and the SYNC gaps' median (ms); per
node the RPDO1 (0x200 + NODE) and TPDO1 (0x180 + NODE) counts and how many
of the intervals between two SYNCs held exactly one of its RPDOs; the
heartbeat count of every producer seen (0x700 + id).
"""

import json
import statistics
import sys
import time

import can


def main():
    iface, seconds = sys.argv[1], float(sys.argv[2])
    nodes = [int(n) for n in sys.argv[3:]]
    bus = can.Bus(interface="socketcan", channel=iface)
    syncs = []
    rpdos = {n: [] for n in nodes}
    tpdos = {n: 0 for n in nodes}
    heartbeats = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = bus.recv(timeout=0.1)
        if m is None or m.is_error_frame or m.is_extended_id:
            continue
        i = m.arbitration_id
        if i == 0x080 and m.dlc == 0:
            syncs.append(m.timestamp)
        elif i - 0x200 in rpdos:
            rpdos[i - 0x200].append(m.timestamp)
        elif i - 0x180 in tpdos:
            tpdos[i - 0x180] += 1
        elif 0x701 <= i <= 0x77F:
            heartbeats[str(i - 0x700)] = heartbeats.get(str(i - 0x700), 0) + 1
    bus.shutdown()
    gaps = [1e3 * (b - a) for a, b in zip(syncs, syncs[1:])]
    per_node = {}
    for n in nodes:
        one = 0
        for a, b in zip(syncs, syncs[1:]):
            if sum(1 for t in rpdos[n] if a < t <= b) == 1:
                one += 1
        per_node[str(n)] = {"rpdo": len(rpdos[n]), "tpdo": tpdos[n], "one_rpdo_per_sync": one}
    print(json.dumps({
        "sync": len(syncs),
        "intervals": max(0, len(syncs) - 1),
        "sync_gap_median_ms": statistics.median(gaps) if gaps else None,
        "nodes": per_node,
        "heartbeats": heartbeats,
    }))


if __name__ == "__main__":
    main()
