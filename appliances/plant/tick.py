"""One plant tick as one compiled call: ball, light samples, event camera, history and truth.

A tick used to be some forty NumPy operations and ten numba calls glued in Python, each with its
own dispatch (a numba call costs about 0.3 µs per array argument before it starts), so the glue
cost more than the physics. :func:`tick_kernel` runs the same steps in the same order with the
same arithmetic (so the same seed gives the same events, bit for bit):

1. the ball: ``mechanics.integrate`` over the tick's physics steps;
2. the samples the event camera sees: times, ball centre, light level (filled by the caller
   while the light ramps, the ramp is NumPy's exp), illumination;
3. the event camera: the rectangle the ball sweeps (or the whole sensor while the light
   changes), the pixels' threshold crossings, then the noise candidates of the tick
   (dvs.py's kernels, called directly);
4. the frame camera's history ring of (t, x, y, light level);
5. the ground-truth record of the tick's end.

Time-ordering the events into the published layout is dvs._assemble, a second call once the
caller has room for them. The scalars travel in two small vectors (``iv`` integers, ``fv``
floats, their slots below), so the call has few arguments.
"""
from __future__ import annotations

import numba
import numpy as np

from appliances.plant.dvs import _noise_kernel, _roi_kernel, _signal_kernel
from appliances.plant.mechanics import integrate

# iv: integer inputs and outputs of one tick
IV_VALVES = 0  # valve bits
IV_STEADY = 1  # 1: the light is at its target (levels = level), 0: the caller filled the levels
IV_REFRACTORY = 2  # µs
IV_NZ_I = 3  # next noise candidate (in and out)
IV_BUTTONS = 4  # button bits for the truth
IV_T1_NS = 5  # truth time stamp
IV_WIDTH = 6  # sensor width (noise pixel index -> u, v)
IV_SIZE = 7
# fv: float inputs of one tick
FV_T_START = 0  # µs since plant time 0
FV_LEVEL = 1  # light level at the tick's start (and all through it when steady)
FV_SHOT = 2  # shot-noise rate for thinning (Hz per pixel) at the tick's mean light level
FV_TCP_X = 3
FV_TCP_Y = 4
FV_ANG_1 = 5
FV_ANG_2 = 6
FV_NEW_LEVEL = 7  # the light's level after the tick (truth)
FV_SIZE = 8
# fp: constants of the plant (set once)
FP_R = 0  # ball radius, mm
FP_BALL_REFL = 1
FP_EPS = 2  # DVS dark-current floor
FP_AMBIENT = 3
FP_LIGHT_ON = 4
FP_MARGIN = 5  # ROI margin, px
FP_P = 6  # 12 values: the event camera's projection K[R | -RC], row-major
FP_SIZE = 18
# samp rows: K+1 samples of the tick
S_T, S_X, S_Y, S_LEVEL, S_ILLUM = range(5)


@numba.njit(cache=True)
def tick_kernel(mstate, vt, mp, traj, offs, samp, maps, last_t, sc_t, sc_x, sc_y, sc_p, sc_l,
                nz_pix, nz_t, nz_pol, nz_lab, nz_keep, hist, truth, iv, fv, fp):
    """Advance the plant by one tick (see the module docstring); returns (signal events,
    all events in the scratch, events lost for room, wall bounces). ``truth[0]`` gets the
    record; ``iv[IV_NZ_I]`` the next noise candidate."""
    K = traj.shape[0]
    # 1. the ball
    x0 = mstate[0]
    y0 = mstate[1]
    bounces = integrate(mstate, iv[IV_VALVES], K, vt, mp, traj)
    # 2. samples: sample 0 is the end of the previous tick
    t_start = fv[FV_T_START]
    ambient = fp[FP_AMBIENT]
    gain = fp[FP_LIGHT_ON] - ambient
    ts = samp[S_T]
    bx = samp[S_X]
    by = samp[S_Y]
    levels = samp[S_LEVEL]
    illum = samp[S_ILLUM]
    bx[0] = x0
    by[0] = y0
    for k in range(K + 1):
        ts[k] = t_start + offs[k]
        if k > 0:
            bx[k] = traj[k - 1, 0]
            by[k] = traj[k - 1, 1]
        if iv[IV_STEADY]:
            levels[k] = fv[FV_LEVEL]
        illum[k] = ambient + gain * levels[k]
    lo = illum[0]
    hi = illum[0]
    for k in range(1, K + 1):
        lo = min(lo, illum[k])
        hi = max(hi, illum[k])
    changing = hi - lo > 1e-9
    # 3. the event camera
    H = maps.shape[1]
    W = maps.shape[2]
    if changing:
        v0, v1, u0, u1 = 0, H, 0, W
    else:
        P = fp[FP_P:FP_P + 12].reshape(3, 4)
        v0, v1, u0, u1 = _roi_kernel(P, bx, by, fp[FP_R], fp[FP_MARGIN], H, W)
    n, lost = _signal_kernel(maps[0], maps[1], maps[2], maps[3], fp[FP_R], fp[FP_BALL_REFL],
                             fp[FP_EPS], bx, by, illum, changing, ts, v0, v1, u0, u1, maps[6],
                             maps[4], maps[5], last_t, iv[IV_REFRACTORY], sc_t, sc_x, sc_y,
                             sc_p, sc_l)
    n_signal = n
    n, iv[IV_NZ_I] = _noise_kernel(nz_pix, nz_t, nz_pol, nz_lab, nz_keep, iv[IV_NZ_I], ts[K],
                                   fv[FV_SHOT], iv[IV_WIDTH], last_t, iv[IV_REFRACTORY], sc_t, sc_x,
                                   sc_y, sc_p, sc_l, n)
    # 4. history ring for the frame camera (oldest first)
    m = hist.shape[0]
    for i in range(m - K):
        for j in range(4):
            hist[i, j] = hist[i + K, j]
    for k in range(K):
        hist[m - K + k, 0] = ts[k + 1]
        hist[m - K + k, 1] = bx[k + 1]
        hist[m - K + k, 2] = by[k + 1]
        hist[m - K + k, 3] = levels[k + 1]
    # 5. truth at the tick's end: the ball's centre projected by the event camera
    x = mstate[0]
    y = mstate[1]
    r = fp[FP_R]
    p = FP_P
    w = fp[p + 8] * x + fp[p + 9] * y + fp[p + 10] * r + fp[p + 11]
    u = (fp[p + 0] * x + fp[p + 1] * y + fp[p + 2] * r + fp[p + 3]) / w
    v = (fp[p + 4] * x + fp[p + 5] * y + fp[p + 6] * r + fp[p + 7]) / w
    rec = truth[0]
    rec["t_ns"] = iv[IV_T1_NS]
    rec["ball_x_mm"] = x
    rec["ball_y_mm"] = y
    rec["ball_vx_mm_s"] = mstate[2]
    rec["ball_vy_mm_s"] = mstate[3]
    rec["ball_u_px"] = u
    rec["ball_v_px"] = v
    rec["tcp_x_mm"] = fv[FV_TCP_X]
    rec["tcp_y_mm"] = fv[FV_TCP_Y]
    rec["motor1_rad"] = fv[FV_ANG_1]
    rec["motor2_rad"] = fv[FV_ANG_2]
    rec["light"] = fv[FV_NEW_LEVEL]
    rec["valves"] = iv[IV_VALVES]
    rec["buttons"] = iv[IV_BUTTONS]
    return n_signal, n, lost, bounces


def new_vectors() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(IV_SIZE, np.int64), np.zeros(FV_SIZE)
