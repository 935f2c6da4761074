"""The world never waits for a reader: a subscriber that falls behind costs it frames, not time.

With zenoh's defaults a put waits up to 1 ms for room in a full link queue, and a fragmented
message (a 300 kB frame) up to 50 ms: with a reader that takes 200 ms per frame, puts of the
default session blocked for ~52 ms now and then (about once in 300 frames here, not every
run). `bus.plant_session` bounds both waits (docs/BENCHMARKS.md, "The plant's stalls").
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from appliances.common import bus
from tests.helpers import free_port

FRAMES = 300
#: a put this long is zenoh's fragment wait (50 ms by default), not the host's scheduling
BLOCKED_S = 0.040


def frame_puts(open_plant_session, reader_s_per_frame: float = 0.2) -> list[float]:
    """The duration of each of FRAMES frame puts at 64 fps to a reader that takes
    `reader_s_per_frame` per frame (its callback runs on zenoh's receiving thread, so its link
    backs up)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    plant = open_plant_session(listen=[ep], connect=[])
    reader = bus.open_session(listen=[], connect=[ep])
    try:
        sub = bus.subscribe(reader, bus.Key.FRAMES, lambda sample: time.sleep(reader_s_per_frame))
        pub = bus.BusPublisher(plant, bus.Key.FRAMES)
        deadline = time.monotonic() + 20
        while not pub.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        meta, image = np.zeros(1, bus.FRAME_META_DTYPE), np.zeros((480, 640), np.uint8)
        took = []
        for k in range(FRAMES):
            meta["index"] = k
            t0 = time.monotonic()
            pub.put([meta, image])
            took.append(time.monotonic() - t0)
            time.sleep(1 / 64)
        sub.undeclare()
        pub.close()
        return took
    finally:
        reader.close()
        plant.close()


@pytest.mark.timeout(120)
def test_a_reader_that_falls_behind_never_blocks_the_plants_put() -> None:
    took = frame_puts(bus.plant_session)
    blocked = [round(t * 1000, 1) for t in took if t >= BLOCKED_S]
    assert not blocked, f"puts blocked for {blocked} ms"
