"""The frame camera: 640x480 8-bit grey at 64 fps (DALSA Genie M640), with exposure and noise.

Each frame integrates the scene over its exposure: the ball's coverage is averaged over several
positions inside the exposure window, so a fast ball is a streak (motion blur). Then sensor noise:
a black level, read noise and shot noise whose variance grows with the signal
(σ² = read² + k·mean, in DN), rounded and clipped to 8 bits. With the table light on the white ball
is ≈ 230 DN on ≈ 30 DN felt; with it off ≈ 17 DN on ≈ 6, inside the noise, so a threshold-band
blob detector that works lit struggles dark.
Noise comes from a bank of seeded normals read at a random offset per frame (one numba pass per
frame instead of 300 000 fresh draws), which is statistically white within a frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from appliances.common.geometry import BALL_RADIUS_MM, FRAME_CAMERA, PinholeCamera
from appliances.plant.scene import SceneParams, background_reflectance

_BANK = 1 << 20


@dataclass(frozen=True, slots=True)
class FrameCamParams:
    fps: float = 64.0
    exposure_s: float = 4e-3
    gain_dn: float = 255.0  # DN per unit irradiance (white, light on, saturates just above)
    black_dn: float = 4.0
    read_noise_dn: float = 2.0
    shot_k_dn: float = 0.5  # shot-noise variance per DN of signal
    blur_samples: int = 8  # ball positions averaged over one exposure


@numba.njit(cache=True, fastmath=True)
def _develop(mean, sigma, bank, offset, out) -> None:
    """out = clip(round(mean + σ·n), 0, 255), n read from the (int8, σ/32) noise bank.
    Flat loop over contiguous arrays with min/max: LLVM vectorises it (≈ 0.4 ns per pixel)."""
    n = mean.size
    m = mean.ravel()
    s = sigma.ravel()
    o = out.ravel()
    b = bank[offset:offset + n]
    for i in range(n):
        o[i] = np.uint8(min(max(m[i] + s[i] * b[i] + 0.5, 0.0), 255.0))


@numba.njit(cache=True)
def _ball_box(xb, yb, pix_mm, bx, by, r, v0, v1, u0, u1, bg, g, black, refl, lut, m_box, s_box) -> None:
    """Mean (DN) and noise σ (bank units) of each pixel of the box the ball covers.

    Coverage is the mean over the exposure samples of each sample's anti-aliased cover; a pixel
    farther than r + pix/2 from the samples' bounding box is uncovered by every sample (0) and
    one nearer than r - pix/2 to its far corner is covered by every sample (1), so only the
    band the edge sweeps is evaluated sample by sample, and there a square root only where that
    sample's edge crosses the pixel (the same numbers: adding 0.0 or 1.0 and K/K are exact).
    The DN arithmetic is NumPy's for these dtypes: reflectance step in float32, the rest in
    float64, rounded to float32; σ from the LUT at a quarter DN.
    """
    K = bx.shape[0]
    xmin = xmax = bx[0]
    ymin = ymax = by[0]
    for k in range(1, K):
        xmin = min(xmin, bx[k])
        xmax = max(xmax, bx[k])
        ymin = min(ymin, by[k])
        ymax = max(ymax, by[k])
    refl32 = np.float32(refl)
    top = lut.shape[0] - 1
    for v in range(v0, v1):
        for u in range(u0, u1):
            xp = xb[v, u]
            yp = yb[v, u]
            pm = pix_mm[v, u]
            dx = max(xmin - xp, 0.0, xp - xmax)
            dy = max(ymin - yp, 0.0, yp - ymax)
            far = r + 0.5 * pm + 1e-6
            ex = max(abs(xp - xmin), abs(xp - xmax))
            ey = max(abs(yp - ymin), abs(yp - ymax))
            near = r - 0.5 * pm - 1e-6
            if dx * dx + dy * dy > far * far:
                cov = 0.0
            elif near > 0.0 and ex * ex + ey * ey < near * near:
                cov = 1.0
            else:  # the same test per sample: only the samples whose edge crosses the pixel
                acc = 0.0
                for k in range(K):
                    d2 = (xp - bx[k]) ** 2 + (yp - by[k]) ** 2
                    if d2 > far * far:
                        continue
                    if near > 0.0 and d2 < near * near:
                        acc += 1.0
                        continue
                    c = 0.5 + (r - math.sqrt(d2)) / pm
                    acc += 0.0 if c <= 0.0 else (1.0 if c >= 1.0 else c)
                cov = acc / K
            b = bg[v, u]
            m = np.float32(black + g * (b + (refl32 - b) * cov))
            i = np.int64(m * 4.0)
            s_box[v - v0, u - u0] = np.float32(lut[0 if i < 0 else (top if i > top else i)])
            m_box[v - v0, u - u0] = m


class FrameCamera:
    def __init__(self, params: FrameCamParams = FrameCamParams(), scene: SceneParams = SceneParams(),
                 camera: PinholeCamera = FRAME_CAMERA, seed: int = 0) -> None:
        self.p = params
        self.scene = scene
        self.cam = camera
        self.rng = np.random.default_rng([seed, 0xF4A])
        # one extra frame's worth so a frame read from any offset < _BANK never wraps
        n_px = camera.width * camera.height
        # stored as int8 in 1/32 σ steps (clipped at ±4σ): a quarter of the memory traffic
        self.bank = np.clip(np.rint(self.rng.standard_normal(_BANK + n_px) * 32), -127, 127).astype(np.int8)
        lut_dn = np.arange(0, 4 * 300 + 1) / 4.0
        self._sigma_lut = np.sqrt(params.read_noise_dn ** 2 + params.shot_k_dn * lut_dn) / 32.0
        self.xb, self.yb = camera.pixel_grid_on_plane(BALL_RADIUS_MM)
        xt, yt = camera.pixel_grid_on_plane(0.0)
        self.bg = background_reflectance(xt, yt, scene, seed).astype(np.float32)
        du = np.hypot(np.gradient(self.xb, axis=1), np.gradient(self.yb, axis=1))
        dv = np.hypot(np.gradient(self.xb, axis=0), np.gradient(self.yb, axis=0))
        self.pix_mm = np.sqrt(du * dv)
        self.ball_px = camera.fx * BALL_RADIUS_MM / (camera.C[2] - BALL_RADIUS_MM)
        self.index = 0
        self._bg_cache: tuple[float, np.ndarray, np.ndarray] | None = None

    def _background(self, gain: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean and σ (in bank units) of the empty table at this gain; cached while the light
        is steady (it only changes during the few ms of a light ramp)."""
        if self._bg_cache is None or self._bg_cache[0] != gain:
            mean = (self.p.black_dn + gain * self.bg).astype(np.float32)
            idx = np.clip((mean * 4).astype(np.int64), 0, len(self._sigma_lut) - 1)
            self._bg_cache = (gain, mean, self._sigma_lut[idx].astype(np.float32))
        return self._bg_cache[1], self._bg_cache[2]

    def skip(self) -> None:
        """A frame nobody will see: not rendered, but its noise offset is drawn all the same,
        so the frames after it are the ones a run that rendered everything gets."""
        self.rng.integers(0, _BANK)
        self.index += 1

    @property
    def period_s(self) -> float:
        return 1.0 / self.p.fps

    def render(self, bx: np.ndarray, by: np.ndarray, illum: float,
               out: np.ndarray | None = None) -> np.ndarray:
        """One exposure: bx, by = ball centre samples across it, illum = mean illumination;
        into ``out`` (a (H, W) uint8 array, e.g. a view into the payload that publishes it) or a
        new image."""
        p = self.p
        g = p.gain_dn * illum
        bx = np.asarray(bx, float)
        by = np.asarray(by, float)
        u, v = self.cam.project(bx, by, BALL_RADIUS_MM)
        m = self.ball_px + 2.0
        H, W = self.bg.shape
        v0, v1 = max(0, int(v.min() - m)), min(H, int(math.ceil(v.max() + m)) + 1)
        u0, u1 = max(0, int(u.min() - m)), min(W, int(math.ceil(u.max() + m)) + 1)
        mean, sigma = self._background(g)
        img = np.empty((H, W), np.uint8) if out is None else out
        offset = int(self.rng.integers(0, _BANK))
        _develop(mean, sigma, self.bank, offset, img)
        if v1 > v0 and u1 > u0:  # the ball: its own mean and noise over the box it covers
            m_box = np.empty((v1 - v0, u1 - u0), np.float32)
            s_box = np.empty((v1 - v0, u1 - u0), np.float32)
            _ball_box(self.xb, self.yb, self.pix_mm, bx, by, BALL_RADIUS_MM, v0, v1, u0, u1,
                      self.bg, g, p.black_dn, self.scene.ball_reflectance, self._sigma_lut,
                      m_box, s_box)
            box = np.empty(m_box.shape, np.uint8)
            _develop(m_box, s_box, self.bank, offset + v0 * W + u0, box)
            img[v0:v1, u0:u1] = box
        self.index += 1
        return img
