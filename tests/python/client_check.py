#!/usr/bin/env python3
"""Exercises the Python client package (clients/python) against a running
daemon for the e2e tests: its typed errors with the daemon's reply codes,
through iceoryx2 and through the gateway socket, and the wire version check.
Prints one JSON object.

    client_check.py --prefix P [--socket PATH] [--mismatch-prefix Q]
"""

import argparse
import json

import fractune_client as ft
from fractune_client import wire


def typed(call):
    try:
        call()
    except ft.FractuneError as e:
        return {"class": type(e).__name__, "code": e.code, "code_name": e.code_name, "message": e.message}
    return None


def errors_of(c, axis):
    return {
        "unknown_axis": typed(lambda: c.status("nosuch")),
        "nothing_staged": typed(lambda: c.apply(axis)),
        "out_of_range": typed(lambda: c.setpoint(axis, 1e9)),
        "rollback": typed(lambda: c.rollback(axis)),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--prefix", required=True)
    ap.add_argument("--socket")
    ap.add_argument("--axis", default="vtol")
    ap.add_argument("--mismatch-prefix")
    a = ap.parse_args()
    out = {"wire_version": ft.WIRE_VERSION}
    shm = ft.connect(prefix=a.prefix)
    st = shm.setpoint(a.axis, 3.25)
    out["setpoint"] = st.setpoint
    out["status"] = [s.axis for s in shm.status()]
    out["shm"] = errors_of(shm, a.axis)
    with shm.watch(a.axis) as w:
        got = w.take(200)
    out["watch"] = {"samples": len(got), "lost": w.lost, "setpoint": got[-1].setpoint, "mode": got[-1].mode}
    if a.socket:
        g = ft.connect(socket=a.socket)
        out["gateway_status"] = [s.axis for s in g.status()]
        out["gateway_setpoint"] = g.setpoint(a.axis, 4.5).setpoint
        out["gateway"] = errors_of(g, a.axis)
        with g.watch(a.axis) as w:
            got = w.take(50)
        out["gateway_watch"] = {"samples": len(got), "setpoint": got[-1].setpoint}
    if a.mismatch_prefix:
        # A client of the first wire version (unversioned names) meets this
        # daemon; and one that creates such a service for `fractune ctl`.
        for s, name in ((wire.Request, "FractuneRequest"), (wire.Response, "FractuneResponse")):
            s.type_name = staticmethod(lambda name=name: name)
        out["old_client"] = typed(lambda: ft.connect(prefix=a.prefix))
        old = ft.connect(prefix=a.mismatch_prefix)  # creates the v1 service: a v1 "daemon"
        print(json.dumps(out), flush=True)
        input()  # held open until the test has run `fractune ctl` against it
        del old
        return
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
