"""``python -m fractune_client``: the wire's layouts, or a probe of a running daemon.

    python -m fractune_client layouts                 # what `fractune ctl layouts` prints, from the ctypes side
    python -m fractune_client probe --prefix fractune --axis servo --samples 1000 [--tune step] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from . import connect, errors, wire


def probe(a: argparse.Namespace) -> int:
    c = connect(prefix=a.prefix, config=a.config, socket=a.socket)
    with c.watch(a.axis) as w:
        samples = w.take(a.samples)
    errs = [abs(s.error) for s in samples]
    out: dict[str, Any] = {
        "axis": a.axis,
        "telemetry": {"samples": w.received, "lost": w.lost, "last_seq": samples[-1].seq,
                      "mean_abs_error": sum(errs) / len(errs)},
    }
    st = c.status(a.axis)[0]
    out["status"] = {"ticks": st.ticks, "rate_hz": st.rate_hz, "active_id": st.active_id,
                     "setpoint": st.setpoint, "measurement": st.measurement}
    rc = 0
    if a.tune:
        try:
            r = c.tune(a.axis, a.tune, wc=a.wc, pm=a.pm, amplitude=a.amplitude, wait=True, timeout_s=a.timeout)
            out["tune"] = {"stage_id": r.stage_id, "retune": r.retune, "gate_passed": r.gate_passed,
                           "staged_pm_deg": r.staged_pm_deg, "staged_gm_db": r.staged_gm_db,
                           "events": r.events, "message": r.message}
        except errors.FractuneError as e:
            out["tune"] = {"error": e.code_name, "code": e.code, "message": e.message}
            rc = 1
    if a.json:
        print(json.dumps(out))
    else:
        t = out["telemetry"]
        print(f"{a.axis}: {t['samples']} samples, {t['lost']} lost, mean |e| {t['mean_abs_error']:.5f}")
        if "tune" in out:
            print(f"retune: {out['tune']}")
    return rc


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m fractune_client", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("layouts", help="this client's wire as JSON")
    p = sub.add_parser("probe", help="read telemetry, then optionally retune")
    p.add_argument("--prefix")
    p.add_argument("--config")
    p.add_argument("--socket")
    p.add_argument("--axis", default="servo")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--tune", choices=sorted(wire.METHODS))
    p.add_argument("--wc", type=float)
    p.add_argument("--pm", type=float)
    p.add_argument("--amplitude", type=float)
    p.add_argument("--timeout", type=float, default=900.0)
    p.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.command == "layouts":
        print(json.dumps(wire.layouts(), indent=2, sort_keys=True))
        return 0
    try:
        return probe(a)
    except errors.FractuneError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
