"""Where things are in the cell: the table, the ball, the 8 air valves and the two cameras.

Table frame (shared with appliances/common/fivebar.py): origin at the table corner on the robot's
left, x along the 400 mm edge nearest the robot, y away from the robot (300 mm), z up from the
table top, millimetres. The robot stands at y < 0.

The cameras are pinhole models (intrinsics K + pose), so pixel <-> table conversions in both
directions come from one model, the same one the plant renders with: what the cell calibrates
against is exactly what the sensors see. Pixel centres are at integer coordinates (OpenCV), u to
the right (column), v down (row); both cameras look down with the far table edge (y = 300) at the
top of the image.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: table top, inside the walls, mm: width (x, along the motor axis) and depth (y)
TABLE_X_MM = 400.0
TABLE_Y_MM = 300.0
#: a table-tennis ball: 40 mm diameter; its centre rolls in the plane z = BALL_RADIUS_MM
BALL_RADIUS_MM = 20.0


@dataclass(frozen=True, slots=True)
class Valve:
    """An air nozzle on a wall: position of its mouth (table frame, at ball-centre height) and
    the unit direction its jet blows in."""

    index: int
    name: str
    x_mm: float
    y_mm: float
    dir_x: float
    dir_y: float


def _valve(index: int, name: str, x: float, y: float, deg: float) -> Valve:
    return Valve(index, name, x, y, round(math.cos(math.radians(deg)), 12), round(math.sin(math.radians(deg)), 12))


_R = BALL_RADIUS_MM
#: the corner nozzles are turned this much toward their wall, so a ball they blow along the wall
#: is also pressed against it instead of drifting off it
TOE_IN_DEG = 12.0
#: Valves 0..3 sit in the corners and blow along a wall, counter-clockwise seen from above
#: (so a ball is handed on from corner to corner); valves 4..7 sit mid-wall and blow across.
VALVES: tuple[Valve, ...] = (
    _valve(0, "corner-near-left", 0.0, _R, -TOE_IN_DEG),  # along the near wall, +x
    _valve(1, "corner-near-right", TABLE_X_MM - _R, 0.0, 90.0 - TOE_IN_DEG),  # along the right wall, +y
    _valve(2, "corner-far-right", TABLE_X_MM, TABLE_Y_MM - _R, 180.0 - TOE_IN_DEG),  # along the far wall, -x
    _valve(3, "corner-far-left", _R, TABLE_Y_MM, 270.0 - TOE_IN_DEG),  # along the left wall, -y
    _valve(4, "mid-left", 0.0, TABLE_Y_MM / 2, 0.0),  # across, +x
    _valve(5, "mid-right", TABLE_X_MM, TABLE_Y_MM / 2, 180.0),  # across, -x
    _valve(6, "mid-near", TABLE_X_MM / 2, 0.0, 90.0),  # across, +y (away from the robot)
    _valve(7, "mid-far", TABLE_X_MM / 2, TABLE_Y_MM, 270.0),  # across, -y (toward the robot)
)
N_VALVES = len(VALVES)


def look_at(position: tuple[float, float, float], target: tuple[float, float, float],
            up: tuple[float, float, float] = (0.0, 1.0, 0.0), roll_deg: float = 0.0) -> np.ndarray:
    """World->camera rotation R (rows = camera x, y, z axes in table coordinates).

    Camera z looks from `position` to `target`; camera -y (image up) leans toward `up`; a roll
    turns the image about the optical axis (a camera is never mounted perfectly square).
    """
    c = np.asarray(position, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    y = -(np.asarray(up, float) - np.dot(up, z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    r = math.radians(roll_deg)
    xr = math.cos(r) * x + math.sin(r) * y
    yr = -math.sin(r) * x + math.cos(r) * y
    return np.vstack([xr, yr, z])


@dataclass(frozen=True)
class PinholeCamera:
    """A calibrated camera: intrinsics (fx, fy, cx, cy in pixels) and pose (R world->camera,
    centre C in table mm). Points map as uv ~ K · R · (P − C)."""

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    R: np.ndarray = field(repr=False)
    C: np.ndarray

    @classmethod
    def mounted(cls, name: str, width: int, height: int, focal_mm: float, pitch_um: float,
                position: tuple[float, float, float], target: tuple[float, float, float],
                roll_deg: float = 0.0) -> PinholeCamera:
        """Build from the lens and sensor data sheet numbers and where the camera hangs."""
        f = focal_mm * 1000.0 / pitch_um
        return cls(name, width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0,
                   look_at(position, target, roll_deg=roll_deg), np.asarray(position, float))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, x_mm, y_mm, z_mm=0.0) -> tuple[np.ndarray, np.ndarray]:
        """Table point(s) -> pixel (u, v), float; works on scalars or arrays."""
        p = np.stack(np.broadcast_arrays(np.asarray(x_mm, float), np.asarray(y_mm, float),
                                         np.asarray(z_mm, float)), axis=-1) - self.C
        cam = p @ self.R.T
        return self.fx * cam[..., 0] / cam[..., 2] + self.cx, self.fy * cam[..., 1] / cam[..., 2] + self.cy

    def table_to_pixel(self, x_mm, y_mm, z_mm=0.0) -> tuple[np.ndarray, np.ndarray]:
        return self.project(x_mm, y_mm, z_mm)

    def pixel_to_table(self, u, v, z_mm=0.0) -> tuple[np.ndarray, np.ndarray]:
        """Pixel(s) -> where the viewing ray meets the plane z = z_mm (use BALL_RADIUS_MM for the
        ball's centre), table mm."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        d_cam = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)
        d = d_cam @ self.R  # camera -> world direction
        s = (z_mm - self.C[2]) / d[..., 2]
        return self.C[0] + s * d[..., 0], self.C[1] + s * d[..., 1]

    def mm_per_px(self, z_mm: float = 0.0) -> float:
        """Footprint of one pixel on the plane z at the image centre (for sizes, not positions)."""
        return float((self.C[2] - z_mm) / self.fx)

    def pixel_grid_on_plane(self, z_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) arrays of the table x, y each pixel centre sees on plane z: what renderers use."""
        v, u = np.mgrid[0:self.height, 0:self.width]
        return self.pixel_to_table(u, v, z_mm)


#: Event camera (SCD 128x128, 40 µm pixels, 6 mm lens) 500 mm above the table, a little left of
#: centre beside the frame camera, aimed at the table centre, mounted with 0.6° of roll.
#: One pixel is ≈ 3.3 mm on the table; the 128 px cover ≈ 427 mm, so the whole table is in view.
EVENT_CAMERA = PinholeCamera.mounted("event", 128, 128, focal_mm=6.0, pitch_um=40.0,
                                     position=(185.0, 150.0, 500.0), target=(200.0, 150.0, 0.0),
                                     roll_deg=0.6)
#: Frame camera (Genie M640: 640x480, 1/3" CCD, 7.4 µm pixels, 8 mm lens) 750 mm above the
#: table, a little right of centre; ≈ 0.69 mm per pixel, the table fills most of the image.
FRAME_CAMERA = PinholeCamera.mounted("frame", 640, 480, focal_mm=8.0, pitch_um=7.4,
                                     position=(215.0, 150.0, 750.0), target=(200.0, 150.0, 0.0),
                                     roll_deg=-0.4)
