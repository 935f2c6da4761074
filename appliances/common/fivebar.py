"""Kinematics of the cell's two-axis robot: a planar five-bar linkage (paper, section III-D).

Shared by the MN (inverse kinematics, every cycle) and the plant (forward kinematics of the drive's
motor angles gives the TCP), so both sides use one geometry and one set of equations.

Frames (all lengths in mm):
- ROBOT frame, as the paper draws it: motor 1 at (0, 0), motor 2 at (D, 0), the TCP at y > 0.
- TABLE frame: origin at one corner of the 400 x 300 mm table, x along the motor axis, y pointing
  away from the robot. The robot frame is the table frame shifted by the position of motor 1.

Angles are RADIANS, each motor angle measured counter-clockwise from +x at its own motor, so
ξ (motor 1) and σ (motor 2) are the absolute directions of the two proximal links L1. The paper
writes degrees; σ = 180° − θ − β there is σ = π − θ − β here.

Equations (the paper's, with its two misprints corrected: it prints 2·h1·L1 under θ and
ξ = ω + θ, and forward kinematics of that result does not return to (X, Y)):
h1² = X² + Y², h2² = (D − X)² + Y²,
γ = acos(X / h1), β = acos((D − X) / h2), ω = acos((h1² + L1² − L2²) / (2·h1·L1)),
θ = acos((h2² + L1² − L2²) / (2·h2·L1)), ξ = ω + γ, σ = π − θ − β.
This is the "elbows out" working mode (each elbow on the outer side of its motor-TCP line) and
the "TCP away from the motors" assembly mode (the TCP lies on the far side of the line through
both elbows); forward() picks that same assembly mode, so forward(inverse(p)) = p.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from appliances.common.geometry import TABLE_X_MM, TABLE_Y_MM  # the table, declared once


@dataclass(frozen=True, slots=True)
class FiveBarGeometry:
    """Link lengths and where the robot stands on the table.

    Defaults: D = 150, L1 = 220, L2 = 320 mm, motor 1 at table (125, −120), i.e. the motors stand
    centred on the table's x (motor 2 at 275) and 120 mm in front of its near edge. They cover the
    whole table in this mode, so they were kept: `table_report()` over the table gives ≥ 38 mm to
    full stretch (far corners), ≥ 20 mm to the fold limit |L1 − L2| (near edge, straight in front
    of motor 1), elbow angles 14°..136° and a distal-link angle at the TCP of 63°..134° (0° and
    180° are singular). The tightest spot, the near edge in front of motor 1, needs at most
    ≈ 18 rad/s of arm speed per m/s of TCP speed. The tests pin these margins.

    singular_margin_rad: inverse() refuses poses closer than this to a singularity (a fully
    stretched or folded arm, or the two distal links in line, where the assembly mode can flip),
    because near there a tiny position change needs a large, fast motor motion.
    """

    D: float = 150.0
    L1: float = 220.0
    L2: float = 320.0
    motor1_table_x: float = 125.0
    motor1_table_y: float = -120.0
    singular_margin_rad: float = math.radians(5.0)

    def __post_init__(self) -> None:
        for name in ("D", "L1", "L2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive length in mm, got {value!r}")
        if self.D >= 2.0 * self.L2:
            raise ValueError(f"D={self.D} must be below 2*L2={2 * self.L2}: the arms cannot meet")
        if not (0.0 <= self.singular_margin_rad < math.pi / 4):
            raise ValueError(f"singular_margin_rad must be in [0, pi/4), got {self.singular_margin_rad!r}")
        for name in ("motor1_table_x", "motor1_table_y"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")

    @classmethod
    def from_mapping(cls, cfg: dict[str, float]) -> FiveBarGeometry:
        """Build from configuration (e.g. a TOML table); unknown keys are an error, not ignored."""
        known = set(cls.__dataclass_fields__)
        unknown = set(cfg) - known
        if unknown:
            raise ValueError(f"unknown geometry keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{k: float(v) for k, v in cfg.items()})

    @property
    def motor2_table(self) -> tuple[float, float]:
        return (self.motor1_table_x + self.D, self.motor1_table_y)


def table_to_robot(geom: FiveBarGeometry, x: float, y: float) -> tuple[float, float]:
    """Table-frame mm -> robot-frame mm (motor 1 at the origin)."""
    return (x - geom.motor1_table_x, y - geom.motor1_table_y)


def robot_to_table(geom: FiveBarGeometry, x: float, y: float) -> tuple[float, float]:
    """Robot-frame mm -> table-frame mm."""
    return (x + geom.motor1_table_x, y + geom.motor1_table_y)


def _acos(c: float) -> float:
    # the callers have range-checked c; this only absorbs rounding at exactly ±1
    return math.acos(1.0 if c > 1.0 else -1.0 if c < -1.0 else c)


def inverse(geom: FiveBarGeometry, x: float, y: float) -> tuple[float, float]:
    """Motor angles (ξ, σ) in radians that put the TCP at robot-frame (x, y) mm.

    Raises ValueError, saying why, for a point out of reach, in front of or on the motor axis,
    too close to a singularity, or reachable only in the other assembly mode: such a target must
    never reach the drive.
    """
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"x={x!r}, y={y!r} is not a finite position")
    D, L1, L2 = geom.D, geom.L1, geom.L2
    where = f"x={x:.1f}, y={y:.1f}"
    if y <= 0.0:
        raise ValueError(f"{where} is not in front of the motors (robot y must be > 0)")
    h1 = math.hypot(x, y)
    h2 = math.hypot(D - x, y)
    m = geom.singular_margin_rad
    # elbow angle at each L1-L2 joint (π = stretched, 0 = folded) must stay within [m, π - m]
    reach_max = math.sqrt(L1 * L1 + L2 * L2 - 2.0 * L1 * L2 * math.cos(math.pi - m))
    reach_min = math.sqrt(L1 * L1 + L2 * L2 - 2.0 * L1 * L2 * math.cos(m))
    for motor, h in ((1, h1), (2, h2)):
        if h > L1 + L2:
            raise ValueError(f"{where} is {h:.1f} mm from motor {motor}, beyond L1+L2={L1 + L2:g}")
        if h > reach_max:
            raise ValueError(
                f"{where} is {h:.1f} mm from motor {motor}, too close to full stretch"
                f" (limit {reach_max:.1f} mm with the singularity margin)")
        if h < abs(L1 - L2):
            raise ValueError(
                f"{where} is {h:.1f} mm from motor {motor}, inside |L1-L2|={abs(L1 - L2):g}")
        if h < reach_min:
            raise ValueError(
                f"{where} is {h:.1f} mm from motor {motor}, too close to the fold limit"
                f" (limit {reach_min:.1f} mm with the singularity margin)")
    gamma = _acos(x / h1)
    beta = _acos((D - x) / h2)
    omega = _acos((h1 * h1 + L1 * L1 - L2 * L2) / (2.0 * h1 * L1))
    theta = _acos((h2 * h2 + L1 * L1 - L2 * L2) / (2.0 * h2 * L1))
    xi = omega + gamma
    sigma = math.pi - theta - beta
    # assembly mode: the TCP must lie on the far (left-hand) side of the line elbow 1 -> elbow 2,
    # with the two distal links not in line (that is where forward() could flip to the other mode)
    e1x, e1y = L1 * math.cos(xi), L1 * math.sin(xi)
    e2x, e2y = D + L1 * math.cos(sigma), L1 * math.sin(sigma)
    ax, ay = e1x - x, e1y - y
    bx, by = e2x - x, e2y - y
    # signed angle at the TCP from the link to elbow 1 to the link to elbow 2, in (0, π) for our
    # assembly mode, negative in the other one
    tcp_angle = math.atan2(ax * by - ay * bx, ax * bx + ay * by)
    if tcp_angle <= m or tcp_angle >= math.pi - m:
        if tcp_angle <= 0.0:
            why = "needs the other assembly mode (TCP between the motors and the elbows)"
        else:
            why = "is too close to the singularity with both distal links in line"
        raise ValueError(
            f"{where} {why}: distal-link angle {math.degrees(tcp_angle):.1f} deg,"
            f" allowed {math.degrees(m):.1f}..{180 - math.degrees(m):.1f}")
    return (xi, sigma)


def forward(geom: FiveBarGeometry, xi: float, sigma: float) -> tuple[float, float]:
    """TCP position (x, y) in robot-frame mm for motor angles ξ, σ in radians.

    Picks the assembly mode inverse() works in (TCP on the far side of the elbow line). Raises
    ValueError if the elbows are more than 2·L2 apart (or coincide): no TCP exists there.
    """
    if not (math.isfinite(xi) and math.isfinite(sigma)):
        raise ValueError(f"xi={xi!r}, sigma={sigma!r} are not finite angles")
    L1, L2 = geom.L1, geom.L2
    e1x, e1y = L1 * math.cos(xi), L1 * math.sin(xi)
    e2x, e2y = geom.D + L1 * math.cos(sigma), L1 * math.sin(sigma)
    dx, dy = e2x - e1x, e2y - e1y
    d = math.hypot(dx, dy)
    if d > 2.0 * L2 or d == 0.0:
        raise ValueError(
            f"xi={math.degrees(xi):.2f} deg, sigma={math.degrees(sigma):.2f} deg put the elbows"
            f" {d:.1f} mm apart; the distal links meet only for 0 < d <= 2*L2={2 * L2:g}")
    half = 0.5 * d
    h = math.sqrt(max(L2 * L2 - half * half, 0.0))
    # midpoint of the elbows plus h along the left-hand normal of elbow1 -> elbow2
    return (0.5 * (e1x + e2x) - h * dy / d, 0.5 * (e1y + e2y) + h * dx / d)


def table_report(geom: FiveBarGeometry, n: int = 81) -> dict[str, float]:
    """Margins of the geometry over an n x n grid of the table, for docs and tests.

    Returns the smallest distance to full stretch and to the fold limit (mm) and the range of
    the distal-link angle at the TCP and of the elbow angles (degrees); raises ValueError
    (from inverse) if any grid point is out of reach.
    """
    D, L1, L2 = geom.D, geom.L1, geom.L2
    stretch = fold = math.inf
    tcp_lo = elbow_lo = math.inf
    tcp_hi = elbow_hi = -math.inf
    for i in range(n):
        for j in range(n):
            xr, yr = table_to_robot(geom, TABLE_X_MM * i / (n - 1), TABLE_Y_MM * j / (n - 1))
            xi, sigma = inverse(geom, xr, yr)
            for h, (ex, ey) in ((math.hypot(xr, yr), (L1 * math.cos(xi), L1 * math.sin(xi))),
                                (math.hypot(D - xr, yr),
                                 (D + L1 * math.cos(sigma), L1 * math.sin(sigma)))):
                stretch = min(stretch, L1 + L2 - h)
                fold = min(fold, h - abs(L1 - L2))
                elbow = math.degrees(math.acos((L1 * L1 + L2 * L2 - h * h) / (2 * L1 * L2)))
                elbow_lo, elbow_hi = min(elbow_lo, elbow), max(elbow_hi, elbow)
            e1 = (L1 * math.cos(xi) - xr, L1 * math.sin(xi) - yr)
            e2 = (D + L1 * math.cos(sigma) - xr, L1 * math.sin(sigma) - yr)
            ang = math.degrees(math.atan2(e1[0] * e2[1] - e1[1] * e2[0],
                                          e1[0] * e2[0] + e1[1] * e2[1]))
            tcp_lo, tcp_hi = min(tcp_lo, ang), max(tcp_hi, ang)
    return {"stretch_margin_mm": stretch, "fold_margin_mm": fold,
            "tcp_angle_min_deg": tcp_lo, "tcp_angle_max_deg": tcp_hi,
            "elbow_angle_min_deg": elbow_lo, "elbow_angle_max_deg": elbow_hi}
