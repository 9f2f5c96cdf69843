"""Streams a trajectory to both joints of the arm with the client's
``follow()``, dropping, delaying and garbling samples on purpose, and prints
what the daemon counted (one JSON object) for the e2e test to check."""

import argparse
import json
import math
import time

import fractune_client as ft
from fractune_client import wire

ap = argparse.ArgumentParser()
ap.add_argument("--prefix", required=True)
a = ap.parse_args()

c = ft.SharedMemoryClient(a.prefix)
start = {axis: c.status(axis)[0].setpoint for axis in ("joint1", "joint2")}
n = 1001
times = [k / 1000.0 for k in range(n)]
traj = {
    axis: [start[axis] + 0.05 * math.sin(math.pi * t) for t in times] for axis in start
}
# One sample beyond joint 1's limits (setpoint_max 2.5): refused, counted.
traj["joint1"][500] = 99.0


def drop(axis: str, k: int) -> bool:
    return axis == "joint2" and k % 10 == 9


def delay(axis: str, k: int) -> float:
    # Joint 1's last five go out 300 ms late (after a 200 ms lead: 100 ms overdue).
    return 0.3 if axis == "joint1" and k >= n - 5 else 0.0


sent = c.follow(traj, times, lead_s=0.2, drop=drop, delay_s=delay)
time.sleep(0.5)
# A repeat of joint 1's last sample from another publisher: out of order.
service = (
    c.node.service_builder(c._iox2.ServiceName.new(f"{a.prefix}/joint1/setpoints"))
    .publish_subscribe(wire.SetpointSample)
    .subscriber_max_buffer_size(wire.SETPOINT_BUFFER)
    .history_size(0)
    .max_publishers(wire.SETPOINT_PUBLISHERS)
    .open_or_create()
)
pub = service.publisher_builder().create()
pub.send_copy(wire.SetpointSample(time_ns=time.monotonic_ns(), seq=n, value=start["joint1"]))
time.sleep(0.3)
out = {"samples": n, "last1": traj["joint1"][-1], "last2": traj["joint2"][-1]}
for axis in ("joint1", "joint2"):
    s = c.status(axis)[0]
    out[axis] = {"sent": len(sent.sent[axis]), "setpoint": s.setpoint, "stream": s.stream}
print(json.dumps(out))
