"""Container health check: healthy when the node's NMT state is OPERATIONAL.

Reads the status file the node writes a few times a second (``--status-file``, JSON from
:mod:`epl.runtime.status`), so checking costs the cycle nothing. Prints one line that Docker keeps in the
container's health log (``docker inspect``). Exit 0 healthy, 1 not (yet).

- a node (role mn/cn): its state is OPERATIONAL; for the MN, every CN it manages too;
- the capture (role capture): it has written frames;
- any other appliance: a ``healthy`` key that is true;
- no file, unreadable, or not rewritten within EPLCELL_STATUS_MAX_AGE_S (default 5 s: a hung
  process is unhealthy even if its last state was good).
Only the standard library: a check runs every 2 s and must start fast.
"""
from __future__ import annotations

import json
import os
import sys
import time

OPERATIONAL = "OPERATIONAL"


def verdict(status: dict) -> tuple[bool, str]:
    role = status.get("role")
    if role in ("mn", "cn"):
        line = f"node {status.get('node')} {status.get('state')}"
        ok = status.get("state") == OPERATIONAL
        cns = status.get("cns") or {}
        if cns:
            line += " | " + " ".join(f"CN{n}={c.get('state')}" for n, c in sorted(cns.items()))
            ok = ok and all(c.get("state") == OPERATIONAL for c in cns.values())
        counters = status.get("counters") or {}
        if "cycles" in counters:
            line += f" | cycles {counters['cycles']} skipped {counters.get('cycles_skipped', 0)}"
        return ok, line
    if role == "capture":
        return status.get("frames", 0) > 0, f"capture {status.get('frames', 0)} frames"
    return bool(status.get("healthy")), f"{role}: {status}"


def main() -> int:
    path = os.environ.get("EPLCELL_STATUS", "/run/eplcell/status.json")
    max_age = float(os.environ.get("EPLCELL_STATUS_MAX_AGE_S", "5"))
    try:
        age = time.time() - os.stat(path).st_mtime
        with open(path) as f:
            status = json.load(f)
    except FileNotFoundError:
        print(f"no status yet ({path})")
        return 1
    except (OSError, ValueError) as exc:
        print(f"unreadable status {path}: {exc}")
        return 1
    if not isinstance(status, dict):
        print(f"status {path} is not a JSON object")
        return 1
    ok, line = verdict(status)
    if age > max_age:
        print(f"stale status ({age:.0f} s old): {line}")
        return 1
    print(line)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
