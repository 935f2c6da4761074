"""The ball on the table: rolling resistance, air drag, walls with restitution, and air jets.

Model (SI inside the formulas, mm and mm/s in the state):
- The ball rolls without slipping, spin otherwise ignored: a force F accelerates it by
  F / (m·k) with k = 1 + I/(m r²) = 5/3 for a thin shell (a table-tennis ball).
- Rolling resistance F_rr = μ_rr·m·g against the velocity; below the speed it would lose in one
  step the ball stops (static friction holds it unless a jet pushes harder than F_rr).
- Air drag ½·ρ·C_d·π r²·v² against the velocity.
- Walls: the normal velocity reverses times the restitution e, the tangential one keeps a share.
- A jet is a round free jet of thrust J from a nozzle of radius r0 that spreads with half-angle α:
  at axial distance s its Gaussian width is w = r0 + s·tan α; the ball (a disc of radius r facing
  the jet) intercepts the share 1 − exp(−r²/w²) of the momentum flux, times exp(−l²/w²) for a
  lateral offset l. So the force falls off with distance (≈ r²/(s tan α)² far away) and only
  pushes along the jet axis. Nothing behind the nozzle is pushed.
The integrator is semi-implicit Euler at a fixed step (default 0.25 ms) in one numba kernel per
call, so a 1 ms plant tick costs a few microseconds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from appliances.common.geometry import BALL_RADIUS_MM, TABLE_X_MM, TABLE_Y_MM, VALVES

G = 9.81


@dataclass(frozen=True, slots=True)
class BallParams:
    radius_mm: float = BALL_RADIUS_MM
    mass_kg: float = 0.0027  # ITTF ball
    inertia_factor: float = 5.0 / 3.0  # 1 + I/(m r^2), thin spherical shell
    rolling_resistance: float = 0.03  # μ_rr on a felt table top
    drag_cd: float = 0.47
    air_density: float = 1.2  # kg/m^3


@dataclass(frozen=True, slots=True)
class WallParams:
    restitution: float = 0.4  # normal velocity kept after a bounce
    tangential_keep: float = 0.95  # tangential velocity kept after an impact (wall friction)
    impact_speed_mm_s: float = 20.0  # slower normal contact is resting contact, not a bounce


@dataclass(frozen=True, slots=True)
class JetParams:
    thrust_n: float = 0.05  # momentum flux at the nozzle (≈ 0.5 bar through a 1 mm orifice)
    nozzle_radius_mm: float = 2.0
    spread_deg: float = 12.0  # half-angle of a free round jet


@dataclass(frozen=True, slots=True)
class MechanicsParams:
    ball: BallParams = BallParams()
    walls: WallParams = WallParams()
    jets: JetParams = JetParams()
    dt_s: float = 0.25e-3
    table_x_mm: float = TABLE_X_MM
    table_y_mm: float = TABLE_Y_MM

    def pack(self) -> np.ndarray:
        """The numbers the kernel needs, precomputed once (a compiled plan, not per-step Python)."""
        b, w, j = self.ball, self.walls, self.jets
        m_eff = b.mass_kg * b.inertia_factor
        area = math.pi * (b.radius_mm / 1000.0) ** 2
        return np.array([
            b.radius_mm,
            b.rolling_resistance * b.mass_kg * G / m_eff * 1000.0,  # 1: rolling decel, mm/s^2
            0.5 * b.air_density * b.drag_cd * area / m_eff / 1000.0,  # 2: drag k, a = k v^2 (mm)
            j.thrust_n / m_eff * 1000.0,  # 3: jet accel at full interception, mm/s^2
            j.nozzle_radius_mm,
            math.tan(math.radians(j.spread_deg)),
            w.restitution,
            w.tangential_keep,
            self.table_x_mm,
            self.table_y_mm,
            self.dt_s,
            w.impact_speed_mm_s,
        ])


def valve_table() -> np.ndarray:
    """(8, 4) nozzle x, y, direction x, y."""
    return np.array([[v.x_mm, v.y_mm, v.dir_x, v.dir_y] for v in VALVES])


@numba.njit(cache=True, fastmath=False)
def jet_accel(x: float, y: float, valves: int, vt: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    r, a_j, r0, tan_a = p[0], p[3], p[4], p[5]
    ax = 0.0
    ay = 0.0
    for i in range(vt.shape[0]):
        if not (valves >> i) & 1:
            continue
        rx = x - vt[i, 0]
        ry = y - vt[i, 1]
        s = rx * vt[i, 2] + ry * vt[i, 3]
        if s <= 0.0:
            continue
        lx = rx - s * vt[i, 2]
        ly = ry - s * vt[i, 3]
        w = r0 + s * tan_a
        share = (1.0 - math.exp(-(r * r) / (w * w))) * math.exp(-(lx * lx + ly * ly) / (w * w))
        ax += a_j * share * vt[i, 2]
        ay += a_j * share * vt[i, 3]
    return ax, ay


@numba.njit(cache=True, fastmath=False, inline="always")
def _off_wall(q: float, vq: float, v_along: float, lo: float, hi: float, e: float, keep: float,
              v_imp: float) -> tuple[float, float, float, int]:
    """The ball past a wall on one axis (q outside lo..hi): reflected back inside with
    restitution e; an impact (normal speed above v_imp) also costs tangential speed (keep).

    Returns (q, normal speed, tangential speed, 1 for an impact else 0).
    """
    wall = lo if q < lo else hi
    q = wall + (wall - q) * e
    hit = 0
    if abs(vq) > v_imp:
        v_along *= keep
        hit = 1
    return q, -vq * e, v_along, hit


@numba.njit(cache=True, fastmath=False)
def integrate(state: np.ndarray, valves: int, n_steps: int, vt: np.ndarray, p: np.ndarray,
              out: np.ndarray) -> int:
    """Advance state [x, y, vx, vy] (mm, mm/s) by n_steps; out[k] = state after step k (k < n).

    Returns the number of wall bounces (for truth and tests).
    """
    r, a_rr, k_d = p[0], p[1], p[2]
    e, keep, X, Y, dt, v_imp = p[6], p[7], p[8], p[9], p[10], p[11]
    x, y, vx, vy = state[0], state[1], state[2], state[3]
    bounces = 0
    for k in range(n_steps):
        ax, ay = jet_accel(x, y, valves, vt, p)
        v = math.sqrt(vx * vx + vy * vy)
        if v > 0.0:
            # drag (quadratic) and rolling resistance (constant) oppose the motion
            a_res = a_rr + k_d * v * v
            dv = a_res * dt
            if dv >= v and math.sqrt(ax * ax + ay * ay) <= a_rr:
                vx = 0.0
                vy = 0.0
            else:
                f = max(0.0, 1.0 - dv / v)
                vx *= f
                vy *= f
        else:  # at rest: static friction holds unless a jet pushes harder than F_rr
            a_j = math.sqrt(ax * ax + ay * ay)
            f = (a_j - a_rr) / a_j if a_j > a_rr else 0.0
            ax *= f
            ay *= f
        vx += ax * dt
        vy += ay * dt
        x += vx * dt
        y += vy * dt
        # walls: an impact (normal speed above v_imp) reverses the normal velocity times e and
        # costs some tangential speed; a ball merely pressed against a wall rolls along it
        if x < r or x > X - r:
            x, vx, vy, hit = _off_wall(x, vx, vy, r, X - r, e, keep, v_imp)
            bounces += hit
        if y < r or y > Y - r:
            y, vy, vx, hit = _off_wall(y, vy, vx, r, Y - r, e, keep, v_imp)
            bounces += hit
        out[k, 0] = x
        out[k, 1] = y
        out[k, 2] = vx
        out[k, 3] = vy
    state[0], state[1], state[2], state[3] = x, y, vx, vy
    return bounces


class Mechanics:
    """The ball's state and a fixed-step integrator; the plant only sets the valve bits."""

    def __init__(self, params: MechanicsParams = MechanicsParams(),
                 start_mm: tuple[float, float] = (TABLE_X_MM / 2, TABLE_Y_MM / 2),
                 start_v_mm_s: tuple[float, float] = (0.0, 0.0)) -> None:
        self.params = params
        self.packed = params.pack()  # the kernel's parameter vector (tick.py takes it too)
        self.vt = valve_table()
        self.state = np.array([*start_mm, *start_v_mm_s], float)
        self.bounces = 0
        self._buf = np.empty((64, 4))

    @property
    def dt_s(self) -> float:
        return self.params.dt_s

    def step(self, n_steps: int, valves: int) -> np.ndarray:
        """Advance n_steps with the given valve bits; returns (n_steps, 4) states (a view, reused)."""
        if self._buf.shape[0] < n_steps:
            self._buf = np.empty((n_steps, 4))
        out = self._buf[:n_steps]
        self.bounces += integrate(self.state, int(valves) & 0xFF, n_steps, self.vt, self.packed, out)
        return out

    def accel(self, x: float, y: float, valves: int) -> tuple[float, float]:
        """Jet acceleration (mm/s²) on a ball at (x, y): for tests and plots."""
        return jet_accel(float(x), float(y), int(valves), self.vt, self.packed)
