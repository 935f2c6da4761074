"""The vision PC's blob detector (paper III-C): grey, region of interest, erode, threshold band,
connected components of a certain size, centroid, pixel -> table millimetres.

The paper's PC ran Sherlock's 'polygonC' detector; this is the same chain in OpenCV, each step a
single library call over the whole image (no per-pixel Python). The millimetres come from the
frame camera's calibration in appliances/common/geometry.py (the pinhole model the plant renders
with), intersecting the centroid's viewing ray with the plane of the ball centre (z = radius).

Parameters are the HMI's (appliances/common/modbus_map.py PARAMS); their ranges and rules are
checked there, so the pipeline and the panel's server agree on what is valid.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from appliances.common import modbus_map
from appliances.common.geometry import BALL_RADIUS_MM, FRAME_CAMERA, PinholeCamera
from appliances.common.modbus_map import BlobStatus

_KERNEL = np.ones((3, 3), np.uint8)


@dataclass(frozen=True, slots=True)
class PipelineParams:
    """What the HMI sets (names = register names of modbus_map.PARAMS)."""

    roi_x: int
    roi_y: int
    roi_w: int
    roi_h: int
    thresh_low: int
    thresh_high: int
    erode_iterations: int
    area_min: int
    area_max: int

    def __post_init__(self) -> None:
        why = modbus_map.check_params(asdict(self))
        if why:
            raise ValueError(f"bad vision parameters: {why}")

    @classmethod
    def for_camera(cls, camera: PinholeCamera = FRAME_CAMERA, *, light_on: bool = True) -> PipelineParams:
        """The register map's defaults for this camera (modbus_map.default_params: what the
        panel's server powers up with)."""
        return cls(**modbus_map.default_params(camera, light_on=light_on))

    def as_raw(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class BlobResult:
    """One frame's outcome. x/y are NaN unless a blob was found (never a stale value)."""

    status: BlobStatus
    x_mm: float
    y_mm: float
    u_px: float
    v_px: float
    area_px: int
    blob_count: int
    proc_ns: int  # pipeline time for this frame (perf counter)


class BlobPipeline:
    """Runs the chain on one frame; parameters can be swapped between frames (set_params)."""

    def __init__(self, params: PipelineParams | None = None, camera: PinholeCamera = FRAME_CAMERA) -> None:
        self.camera = camera
        self.params = params or PipelineParams.for_camera(camera)
        self.frames = 0
        self.bad_frames = 0

    def set_params(self, params: PipelineParams) -> None:
        self.params = params

    def process(self, image: np.ndarray) -> BlobResult:
        t0 = time.perf_counter_ns()
        p = self.params
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if image.dtype != np.uint8 or image.shape != (self.camera.height, self.camera.width):
            self.bad_frames += 1
            raise ValueError(f"frame {image.shape} {image.dtype}, camera gives "
                             f"({self.camera.height}, {self.camera.width}) uint8")
        roi = image[p.roi_y:p.roi_y + p.roi_h, p.roi_x:p.roi_x + p.roi_w]
        if p.erode_iterations:
            roi = cv2.erode(roi, _KERNEL, iterations=p.erode_iterations)
        band = cv2.inRange(roi, p.thresh_low, p.thresh_high)
        # The components are labelled inside the bounding box of the band's pixels only: the
        # same components, labels and stats, without a label image of the whole ROI. On the
        # 589 x 440 default ROI with one ball that took 2.1 of the frame's 2.3 ms (a fresh
        # 1 MiB label image each frame, page faults in the kernel), the box 0.13 ms
        # (docs/bench_vision.md, "Labelling the band's box").
        bx, by, bw, bh = cv2.boundingRect(band)
        if bw == 0:
            n = 0
        else:
            n, _labels, stats, cents = cv2.connectedComponentsWithStats(
                band[by:by + bh, bx:bx + bw], connectivity=8, ltype=cv2.CV_32S)
        areas = stats[1:n, cv2.CC_STAT_AREA] if n > 1 else np.zeros(0, np.int32)
        keep = np.flatnonzero((areas >= p.area_min) & (areas <= p.area_max))
        self.frames += 1
        if keep.size == 0:
            return BlobResult(BlobStatus.NO_BLOB, math.nan, math.nan, math.nan, math.nan, 0, 0,
                              time.perf_counter_ns() - t0)
        k = keep[np.argmax(areas[keep])]
        u = float(cents[1 + k, 0]) + bx + p.roi_x
        v = float(cents[1 + k, 1]) + by + p.roi_y
        x, y = self.camera.pixel_to_table(u, v, BALL_RADIUS_MM)
        status = BlobStatus.OK if keep.size == 1 else BlobStatus.SEVERAL_BLOBS
        return BlobResult(status, float(x), float(y), u, v, int(areas[k]), int(keep.size),
                          time.perf_counter_ns() - t0)
