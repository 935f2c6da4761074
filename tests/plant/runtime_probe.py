"""For test_bus: the names of zenoh's threads in a process whose cell sessions (bus.open_session,
bus.plant_session) have passed samples both ways. Prints a JSON list of the thread names other
than the main thread's."""
from __future__ import annotations

import json
import os
import sys
import time

from appliances.common import bus


def main(endpoint: str) -> None:
    a = bus.plant_session(listen=[endpoint])
    b = bus.client_session(connect=[endpoint], listen=[])
    got: list[int] = []
    try:
        sub = bus.subscribe(b, "cell/test/runtime", lambda s: got.append(1))
        pub = a.declare_publisher("cell/test/runtime")
        deadline = time.monotonic() + 10
        while len(got) < 20 and time.monotonic() < deadline:
            pub.put(b"x")
            time.sleep(0.01)
        names = sorted({open(f"/proc/self/task/{t}/comm").read().strip()
                        for t in os.listdir("/proc/self/task") if int(t) != os.getpid()})
        sub.undeclare()
    finally:
        b.close()
        a.close()
    print(json.dumps({"samples": len(got), "threads": names}))


if __name__ == "__main__":
    main(sys.argv[1])
