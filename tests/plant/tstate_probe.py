"""For test_bus: whether a zenoh callback's thread state outlives one sample, first with
zenoh-python's own callback (the control), then with bus.subscribe, in this fresh process.
Prints {"plain": [...], "kept": [...]}: per sample, whether a threading.local value set by an
earlier callback on the same thread was still there."""
from __future__ import annotations

import json
import sys
import threading
import time

from appliances.common import bus


def survival(endpoint: str, subscribe) -> list[bool]:
    a = bus.open_session(listen=[endpoint])
    b = bus.open_session(listen=[], connect=[endpoint])
    local = threading.local()
    seen: list[bool] = []
    try:
        def on_sample(sample: object) -> None:
            seen.append(getattr(local, "mark", False))
            local.mark = True

        sub = subscribe(b, "cell/test/tstate", on_sample)
        pub = a.declare_publisher("cell/test/tstate")
        deadline = time.monotonic() + 10
        while len(seen) < 30 and time.monotonic() < deadline:
            pub.put(b"x")
            time.sleep(0.01)
        sub.undeclare()
    finally:
        b.close()
        a.close()
    return seen


def main(endpoint: str) -> None:
    import zenoh

    plain = survival(endpoint, lambda s, k, cb: s.declare_subscriber(
        k, zenoh.handlers.Callback(cb, indirect=False)))
    kept = survival(endpoint, bus.subscribe)
    print(json.dumps({"plain": plain, "kept": kept}))


if __name__ == "__main__":
    main(sys.argv[1])
