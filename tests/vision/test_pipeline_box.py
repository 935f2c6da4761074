"""The pipeline labels only the bounding box of the band's pixels (appliances/vision_pc/pipeline.py):
the same blob, status and centroid as labelling the whole ROI, which is the reference here, on
frames that are empty, hold one ball, several, blobs on the ROI's edges, and speckle."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from appliances.common.geometry import FRAME_CAMERA
from appliances.common.modbus_map import BlobStatus
from appliances.vision_pc.pipeline import _KERNEL, BlobPipeline, PipelineParams

PARAMS = PipelineParams.for_camera(FRAME_CAMERA)


def whole_roi(image: np.ndarray, p: PipelineParams) -> tuple[BlobStatus, float, float, int, int]:
    """The chain as it was: connected components over the whole ROI."""
    roi = image[p.roi_y:p.roi_y + p.roi_h, p.roi_x:p.roi_x + p.roi_w]
    if p.erode_iterations:
        roi = cv2.erode(roi, _KERNEL, iterations=p.erode_iterations)
    band = cv2.inRange(roi, p.thresh_low, p.thresh_high)
    n, _, stats, cents = cv2.connectedComponentsWithStats(band, connectivity=8, ltype=cv2.CV_32S)
    areas = stats[1:n, cv2.CC_STAT_AREA]
    keep = np.flatnonzero((areas >= p.area_min) & (areas <= p.area_max))
    if keep.size == 0:
        return BlobStatus.NO_BLOB, math.nan, math.nan, 0, 0
    k = keep[np.argmax(areas[keep])]
    status = BlobStatus.OK if keep.size == 1 else BlobStatus.SEVERAL_BLOBS
    return (status, float(cents[1 + k, 0]) + p.roi_x, float(cents[1 + k, 1]) + p.roi_y,
            int(areas[k]), int(keep.size))


def frame(rng: np.random.Generator, kind: str) -> np.ndarray:
    h, w = FRAME_CAMERA.height, FRAME_CAMERA.width
    img = rng.integers(0, 90, (h, w)).astype(np.uint8)
    p = PARAMS
    if kind == "speckle":  # bright single pixels: band pixels, no blob of the ball's size
        ys, xs = rng.integers(0, h, 300), rng.integers(0, w, 300)
        img[ys, xs] = 255
    n_balls = {"empty": 0, "speckle": 1, "one": 1, "several": 3, "edge": 2}[kind]
    for _ in range(n_balls):
        r = int(rng.integers(19, 40))
        if kind == "edge":  # centred on a side of the ROI: part of it is cut off
            cx = int(rng.choice([p.roi_x, p.roi_x + p.roi_w - 1]))
            cy = int(rng.integers(p.roi_y, p.roi_y + p.roi_h))
        else:
            cx = int(rng.integers(p.roi_x, p.roi_x + p.roi_w))
            cy = int(rng.integers(p.roi_y, p.roi_y + p.roi_h))
        cv2.circle(img, (cx, cy), r, int(rng.integers(160, 256)), -1)
    return img


@pytest.mark.parametrize("kind", ["empty", "speckle", "one", "several", "edge"])
def test_the_box_gives_what_the_whole_roi_gives(kind: str) -> None:
    rng = np.random.default_rng(sum(map(ord, kind)))
    pipe = BlobPipeline(PARAMS)
    seen = set()
    for _ in range(60):
        img = frame(rng, kind)
        got = pipe.process(img)
        status, u, v, area, count = whole_roi(img, PARAMS)
        seen.add(status)
        assert got.status is status
        assert (got.area_px, got.blob_count) == (area, count)
        if status is BlobStatus.NO_BLOB:
            assert math.isnan(got.u_px) and math.isnan(got.v_px)
        else:
            assert got.u_px == pytest.approx(u, abs=1e-9)
            assert got.v_px == pytest.approx(v, abs=1e-9)
    # the frames reach what each kind is for (else the comparison proves little)
    expected = {"empty": BlobStatus.NO_BLOB, "several": BlobStatus.SEVERAL_BLOBS,
                "one": BlobStatus.OK}
    if kind in expected:
        assert expected[kind] in seen
    if kind == "edge":
        assert len(seen) >= 2
