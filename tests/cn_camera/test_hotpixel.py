"""The hot-pixel mask: learns while letting events through, then drops only the hot pixels."""
from __future__ import annotations

import numpy as np

from appliances.cn_camera.hotpixel import HotPixelMask
from appliances.common.events import EVENT_DTYPE


def scene(seconds: float, seed: int = 1) -> np.ndarray:
    """Pixel (5, 7) at 100 Hz, (90, 3) at 25 Hz, and 0.5 Hz shot noise on a 32×32 sensor."""
    rng = np.random.default_rng(seed)
    parts = []
    for (x, y), hz in (((5, 7), 100.0), ((90 % 32, 3), 25.0)):
        n = int(hz * seconds)
        parts.append((np.sort(rng.uniform(0, seconds * 1e6, n)), np.full(n, x), np.full(n, y)))
    n = int(0.5 * 32 * 32 * seconds)
    parts.append((rng.uniform(0, seconds * 1e6, n), rng.integers(0, 32, n), rng.integers(0, 32, n)))
    t = np.concatenate([p[0] for p in parts])
    order = np.argsort(t, kind="stable")
    out = np.zeros(len(t), EVENT_DTYPE)
    out["t"] = t[order].astype(np.int64)
    out["x"] = np.concatenate([p[1] for p in parts])[order]
    out["y"] = np.concatenate([p[2] for p in parts])[order]
    return out


def test_the_mask_learns_then_drops_the_hot_pixels_only():
    ev = scene(4.0)
    mask = HotPixelMask(32, 32, learn_ms=2000, min_hz=10)
    passed = [mask(ev[i:i + 50]) for i in range(0, len(ev), 50)]  # ~80 ms each
    assert not mask.learning and sorted(mask.hot_pixels) == [(5, 7), (26, 3)]
    late = np.concatenate(passed)
    late = late[late["t"] >= 2_200_000]
    hot = ((late["x"] == 5) & (late["y"] == 7)) | ((late["x"] == 26) & (late["y"] == 3))
    assert not hot.any()
    noise = ev[ev["t"] >= 2_200_000]
    cold = ~(((noise["x"] == 5) & (noise["y"] == 7)) | ((noise["x"] == 26) & (noise["y"] == 3)))
    assert len(late) == int(cold.sum())  # every other event kept
    assert mask.dropped > 0


def test_learning_again_forgets_the_old_mask():
    mask = HotPixelMask(32, 32, learn_ms=1000, min_hz=10)
    mask(scene(1.5))
    assert mask.masked == 2
    mask.restart()
    assert mask.learning and mask.masked == 0
    quiet = scene(1.5)
    quiet = quiet[(quiet["x"] != 5) & (quiet["x"] != 26)]
    mask(quiet)
    assert not mask.learning and mask.masked == 0


def test_learn_ms_zero_is_off():
    mask = HotPixelMask(32, 32, learn_ms=0)
    ev = scene(1.0)
    assert not mask.learning and len(mask(ev)) == len(ev)


def test_a_slow_ball_while_learning_is_not_masked():
    # a blob 5 px wide crossing slowly fires many events per pixel, like a hot pixel does,
    # but its neighbours fire as much: it must stay visible
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 2e6, 20000)).astype(np.int64)
    cx = 5 + t / 2e6 * 20  # 10 px/s
    ev = np.zeros(len(t), EVENT_DTYPE)
    ev["t"] = t
    ev["x"] = np.clip(np.round(cx + rng.uniform(-2.5, 2.5, len(t))), 0, 31).astype(np.int16)
    ev["y"] = np.clip(np.round(16 + rng.uniform(-2.5, 2.5, len(t))), 0, 31).astype(np.int16)
    hot = np.zeros(300, EVENT_DTYPE)
    hot["t"] = np.linspace(0, 2e6, 300).astype(np.int64)
    hot["x"], hot["y"] = 2, 30
    both = np.concatenate([ev, hot])
    both = both[np.argsort(both["t"], kind="stable")]
    mask = HotPixelMask(32, 32, learn_ms=2000, min_hz=10)
    mask(both[:-1])
    mask(both[-1:].copy())
    late = both[-1:].copy()
    late["t"] += 3_000_000
    mask(late)
    assert mask.hot_pixels == [(2, 30)]
