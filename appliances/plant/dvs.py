"""The event camera: the standard DVS pixel model (as in ESIM / v2e), 128x128.

Per pixel: the log of the irradiance, log(I + ε) (ε: the dark-current floor), is compared with the
level memorised at the pixel's last event; each time it moves by the pixel's own contrast
threshold (C_on / C_off, drawn once per pixel, N(0.2, σ)) an event of polarity ±1 is emitted and
the memorised level moves by one threshold. The irradiance is sampled at every physics step and
linearly interpolated in log space between samples, so an event's timestamp is the interpolated
crossing time, not a frame time. After an event the pixel is blind for the refractory period; a
crossing inside it still moves the memorised level (the pixel sits in reset and follows its input)
but emits nothing.

Noise is drawn as Poisson processes per pixel, independent of the signal: leak events (ON, a
constant rate), shot noise (random polarity, its rate rising from `shot_rate_lit_hz` to
`shot_rate_dark_hz` as the table light goes off) and a few hot pixels firing at tens to hundreds of
Hz. Noise events obey the refractory period of the pixel they land on (checked after the signal of
the same step: a simplification) and leave the memorised level alone.

Labels: an event is BALL when the ball covered its pixel at either end of the step that produced
it, otherwise LIGHT (the table light changing is the only other cause of irradiance change);
noise is NOISE or HOT_PIXEL. Only the rectangle the ball sweeps is evaluated unless the light is
changing (then the whole sensor is): pixels outside see no change, and the kernels are numba,
so a 1 ms tick costs tens of microseconds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from appliances.common.events import EventLabel
from appliances.common.geometry import BALL_RADIUS_MM, EVENT_CAMERA, PinholeCamera
from appliances.plant.scene import SceneParams, background_reflectance

#: noise is drawn this far ahead in one go
NOISE_BLOCK_US = 100_000
_BALL = int(EventLabel.BALL)
_LIGHT = int(EventLabel.LIGHT)


@dataclass(frozen=True, slots=True)
class DVSParams:
    threshold: float = 0.2  # mean contrast threshold, log units (ON and OFF)
    threshold_sigma: float = 0.03  # pixel-to-pixel spread
    threshold_min: float = 0.05
    refractory_us: float = 500.0
    log_eps: float = 2e-3  # dark-current floor, in the scene's irradiance units
    leak_rate_hz: float = 0.1  # ON leak events per pixel
    shot_rate_lit_hz: float = 0.2  # shot noise per pixel, light on
    shot_rate_dark_hz: float = 1.0  # ... light off (fewer photons, more noise)
    hot_pixels: int = 5
    hot_rate_hz: tuple[float, float] = (20.0, 200.0)  # each hot pixel's rate drawn in this range


@numba.njit(cache=True)
def _cover(x: float, y: float, bx: float, by: float, r: float, pix: float) -> float:
    d = math.sqrt((x - bx) ** 2 + (y - by) ** 2)
    c = 0.5 + (r - d) / pix
    return 0.0 if c <= 0.0 else (1.0 if c >= 1.0 else c)


@numba.njit(cache=True)
def _signal_kernel(xb, yb, pix_mm, bg, r_mm, ball_refl, eps, bx, by, illum, changing, ts,
                   v0, v1, u0, u1, lref, c_on, c_off, last_t, refr,
                   out_t, out_x, out_y, out_p, out_l) -> tuple[int, int]:
    """Threshold crossings of every pixel in rows v0..v1-1, columns u0..u1-1 over the samples.

    ts: K+1 sample times (µs since the plant's start), bx/by/illum: ball and illumination there.
    Returns (events written, events lost for lack of room).
    """
    n = 0
    lost = 0
    cap = out_t.shape[0]
    K = ts.shape[0] - 1
    for v in range(v0, v1):
        for u in range(u0, u1):
            xp = xb[v, u]
            yp = yb[v, u]
            pm = pix_mm[v, u]
            b = bg[v, u]
            cov_prev = _cover(xp, yp, bx[0], by[0], r_mm, pm)
            if not changing:  # steady light: a pixel the ball's edge never crosses sees nothing
                same = True
                for k in range(1, K + 1):
                    if _cover(xp, yp, bx[k], by[k], r_mm, pm) != cov_prev:
                        same = False
                        break
                if same:
                    continue
            prev = math.log(illum[0] * (b + (ball_refl - b) * cov_prev) + eps)
            ref = lref[v, u]
            con = c_on[v, u]
            coff = c_off[v, u]
            lt = last_t[v, u]
            for k in range(1, K + 1):
                cov = _cover(xp, yp, bx[k], by[k], r_mm, pm)
                cur = math.log(illum[k] * (b + (ball_refl - b) * cov) + eps)
                lab = _BALL if (cov > 0.0 or cov_prev > 0.0) else _LIGHT
                span = cur - prev
                while cur - ref >= con or ref - cur >= coff:
                    if cur > ref:
                        level = ref + con
                        pol = 1
                    else:
                        level = ref - coff
                        pol = -1
                    frac = (level - prev) / span if span != 0.0 else 1.0
                    frac = 0.0 if frac < 0.0 else (1.0 if frac > 1.0 else frac)
                    t = np.int64(ts[k - 1] + frac * (ts[k] - ts[k - 1]) + 0.5)
                    ref = level
                    if t - lt >= refr:
                        lt = t
                        if n < cap:
                            out_t[n] = t
                            out_x[n] = u
                            out_y[n] = v
                            out_p[n] = pol
                            out_l[n] = lab
                            n += 1
                        else:
                            lost += 1
                prev = cur
                cov_prev = cov
            lref[v, u] = ref
            last_t[v, u] = lt
    return n, lost


@numba.njit(cache=True)
def _noise_kernel(pix, t, pol, lab, keep, i0, t_end, rate, width, last_t, refr, out_t, out_x, out_y,
                  out_p, out_l, n0) -> tuple[int, int]:
    """Append the noise candidates from index i0 with t < t_end (time-ordered) kept by thinning
    (keep < rate) that fall outside their pixel's refractory period. Returns (n, next index)."""
    n = n0
    i = i0
    while i < pix.shape[0] and t[i] < t_end:
        i += 1
        if keep[i - 1] >= rate:
            continue
        j = i - 1
        v = pix[j] // width
        u = pix[j] - v * width
        if t[j] - last_t[v, u] >= refr and n < out_t.shape[0]:
            last_t[v, u] = t[j]
            out_t[n] = t[j]
            out_x[n] = u
            out_y[n] = v
            out_p[n] = pol[j]
            out_l[n] = lab[j]
            n += 1
    return n, i


@numba.njit(cache=True)
def _assemble(out_t, out_x, out_y, out_p, out_l, n, t0_us, ev, lab) -> None:
    """Time-order the first n events into the EVENT_DTYPE array and the label array."""
    order = np.argsort(out_t[:n], kind="mergesort")
    for i in range(n):
        k = order[i]
        ev[i]["t"] = out_t[k] + t0_us
        ev[i]["x"] = out_x[k]
        ev[i]["y"] = out_y[k]
        ev[i]["p"] = out_p[k]
        lab[i] = out_l[k]


@numba.njit(cache=True)
def _roi_kernel(P, bx, by, z, margin, H, W) -> tuple[int, int, int, int]:
    """Pixel rectangle (v0, v1, u0, u1) the ball covers over the samples (P = K[R | -RC])."""
    umin = vmin = 1e9
    umax = vmax = -1e9
    for k in range(bx.shape[0]):
        w = P[2, 0] * bx[k] + P[2, 1] * by[k] + P[2, 2] * z + P[2, 3]
        u = (P[0, 0] * bx[k] + P[0, 1] * by[k] + P[0, 2] * z + P[0, 3]) / w
        v = (P[1, 0] * bx[k] + P[1, 1] * by[k] + P[1, 2] * z + P[1, 3]) / w
        umin = min(umin, u)
        umax = max(umax, u)
        vmin = min(vmin, v)
        vmax = max(vmax, v)
    return (max(0, int(math.floor(vmin - margin))), min(H, int(math.ceil(vmax + margin)) + 1),
            max(0, int(math.floor(umin - margin))), min(W, int(math.ceil(umax + margin)) + 1))


class EventCamera:
    """A DVS of `camera`'s resolution looking at the scene, advanced by the plant's tick kernel
    (tick.py), which reads and updates the per-pixel maps, the refractory times, the scratch
    event buffers and the noise block kept here."""

    #: the per-pixel float maps, stacked in one array so the tick kernel takes one argument
    MAPS = ("xb", "yb", "pix_mm", "bg", "c_on", "c_off", "lref")

    def __init__(self, params: DVSParams = DVSParams(), scene: SceneParams = SceneParams(),
                 camera: PinholeCamera = EVENT_CAMERA, seed: int = 0, t0_us: int = 0) -> None:
        self.p = params
        self.scene = scene
        self.cam = camera
        self.t0_us = t0_us  # CLOCK_REALTIME µs of plant time 0
        H, W = camera.height, camera.width
        self.rng = np.random.default_rng([seed, 0xD45])
        self.maps = np.zeros((len(self.MAPS), H, W))
        self.xb, self.yb, self.pix_mm, self.bg, self.c_on, self.c_off, self.lref = self.maps
        self.xb[...], self.yb[...] = camera.pixel_grid_on_plane(BALL_RADIUS_MM)
        xt, yt = camera.pixel_grid_on_plane(0.0)
        self.bg[...] = background_reflectance(xt, yt, scene, seed)
        # pixel footprint on the ball's plane, for anti-aliased coverage of the ball's edge
        self.pix_mm[...] = self._footprint()
        self.c_on[...] = np.maximum(self.rng.normal(params.threshold, params.threshold_sigma, (H, W)),
                                    params.threshold_min)
        self.c_off[...] = np.maximum(self.rng.normal(params.threshold, params.threshold_sigma, (H, W)),
                                     params.threshold_min)
        self.last_t = np.full((H, W), -(1 << 40), np.int64)
        self.hot_idx = self.rng.choice(H * W, params.hot_pixels, replace=False).astype(np.int64)
        self.hot_rate = self.rng.uniform(*params.hot_rate_hz, params.hot_pixels)
        self.ball_px = camera.fx * BALL_RADIUS_MM / (camera.C[2] - BALL_RADIUS_MM)
        self.lost = 0
        self._cap = 0
        self._alloc(1 << 16)
        self._nz: tuple[np.ndarray, ...] | None = None
        self._nz_end = 0.0
        self.nz_i = 0  # next noise candidate of the block
        self.P = camera.K @ np.hstack([camera.R, -(camera.R @ camera.C)[:, None]])

    def _footprint(self) -> np.ndarray:
        du = np.hypot(np.gradient(self.xb, axis=1), np.gradient(self.yb, axis=1))
        dv = np.hypot(np.gradient(self.xb, axis=0), np.gradient(self.yb, axis=0))
        return np.sqrt(du * dv)

    def _alloc(self, cap: int) -> None:
        """Scratch room for `cap` unsorted events (the kernels never write past it)."""
        self._cap = cap
        self.sc_t = np.empty(cap, np.int64)
        self.sc_x = np.empty(cap, np.int16)
        self.sc_y = np.empty(cap, np.int16)
        self.sc_p = np.empty(cap, np.int8)
        self.sc_l = np.empty(cap, np.uint8)

    def reset(self, ball_xy: tuple[float, float], illum: float) -> None:
        """Memorise the current scene in every pixel (a sensor that has settled)."""
        cov = np.clip(0.5 + (BALL_RADIUS_MM - np.hypot(self.xb - ball_xy[0], self.yb - ball_xy[1]))
                      / self.pix_mm, 0.0, 1.0)
        refl = self.bg + (self.scene.ball_reflectance - self.bg) * cov
        self.lref[...] = np.log(illum * refl + self.p.log_eps)

    def prepare(self, t0_us: float, t1_us: float, n_samples: int) -> tuple[np.ndarray, ...]:
        """Before a tick over plant time [t0_us, t1_us] with n_samples physics steps: the noise
        block covering it (drawn ahead in blocks, see _noise_block) and scratch room for the worst
        case (every pixel crossing 8 times per step, as the signal kernel caps it, plus every
        candidate left in the block). Returns the block's arrays for the kernel."""
        if self._nz is None or t0_us >= self._nz_end:
            while self._nz is None or t0_us >= self._nz_end:  # a new block replaces the old
                self._noise_block(self._nz_end if self._nz is not None else t0_us)
        while t1_us > self._nz_end:  # the tick crosses the block's end: the next one follows
            rest = tuple(a[self.nz_i:] for a in self._nz)
            self._noise_block(self._nz_end)
            self._nz = tuple(np.concatenate([r, a]) for r, a in zip(rest, self._nz))
        need = 8 * self.cam.height * self.cam.width * n_samples + len(self._nz[0]) - self.nz_i + 1
        if need > self._cap:
            self._alloc(need)
        return self._nz

    def assemble(self, n: int, events: np.ndarray, labels: np.ndarray) -> None:
        """Time-order the tick's first n scratch events into events/labels (room for n)."""
        _assemble(self.sc_t, self.sc_x, self.sc_y, self.sc_p, self.sc_l, n, self.t0_us, events,
                  labels)

    def noise_rate_hz(self, light_level: float) -> tuple[float, float]:
        """(leak, shot) rate per pixel at this light level (0 = off, 1 = on)."""
        p = self.p
        return p.leak_rate_hz, p.shot_rate_dark_hz + (p.shot_rate_lit_hz - p.shot_rate_dark_hz) * light_level

    def _noise_block(self, t0: float) -> None:
        """Draw NOISE_BLOCK_US of noise candidates at the highest rates (light off).

        Drawing in blocks keeps numpy's per-call cost off the 1 ms tick; shot noise is thinned
        to the current light level when it is used (thinning a Poisson process is exact).
        """
        H, W = self.cam.height, self.cam.width
        dt = NOISE_BLOCK_US * 1e-6
        rng = self.rng
        leak, shot = self.noise_rate_hz(0.0)
        shot = max(shot, self.noise_rate_hz(1.0)[1])
        n_leak = rng.poisson(leak * H * W * dt)
        n_shot = rng.poisson(shot * H * W * dt)
        hot_n = rng.poisson(self.hot_rate * dt)
        m = n_leak + n_shot + int(hot_n.sum())
        pix = np.concatenate([rng.integers(0, H * W, n_leak + n_shot), np.repeat(self.hot_idx, hot_n)])
        t = (t0 + rng.random(m) * NOISE_BLOCK_US).astype(np.int64)
        pol = np.where(rng.random(m) < 0.5, -1, 1).astype(np.int8)
        pol[:n_leak] = 1
        lab = np.full(m, int(EventLabel.NOISE), np.uint8)
        lab[n_leak + n_shot:] = int(EventLabel.HOT_PIXEL)
        # keep: leak and hot always; shot with probability rate(light)/shot, by this uniform
        keep_u = rng.random(m)
        keep_u[:n_leak] = 0.0
        keep_u[n_leak + n_shot:] = 0.0
        o = np.argsort(t, kind="stable")
        self._nz = (pix[o], t[o], pol[o], lab[o], keep_u[o] * shot)
        self._nz_end = t0 + NOISE_BLOCK_US
        self.nz_i = 0
