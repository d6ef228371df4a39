#!/usr/bin/env python3
"""Renders one camera's video of the end-effector marker for the camera pipeline test.

    render_marker_video.py REQUEST.json OUT.mkv

REQUEST: {"fps", "width", "height", "dictionary", "marker_id", "blur_px", "noise_grey",
"seed", "frames": [null | [[u, v] × 4], ...]}: per frame the marker's four outer corners
(ArUco order: the marker image's top-left, top-right, bottom-right, bottom-left) as the
simulator projects them, in OpenCV's pixel-centre convention, or null for a frame without
the marker. Each frame: the marker image (with its white quiet zone of one cell) warped by
the homography of its corners onto a grey background, rendered 8× supersampled and averaged
down (area-correct edges), Gaussian blur (sigma blur_px), Gaussian noise (sigma noise_grey
grey levels); written losslessly (FFV1).
"""

import json
import sys

import cv2
import numpy as np

SUPER = 8


def marker_texture(dictionary: str, marker_id: int, cell: int = 32):
    """The marker with a one-cell white margin, and its outer corners in texture pixels."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = d.markerSize + 2
    side = cells * cell
    img = cv2.aruco.generateImageMarker(d, marker_id, side)
    tex = cv2.copyMakeBorder(img, cell, cell, cell, cell, cv2.BORDER_CONSTANT, value=255)
    # Pixel edges, in the pixel-centre convention: the marker spans [cell - 0.5, cell + side - 0.5].
    a, b = cell - 0.5, cell + side - 0.5
    corners = np.array([[a, a], [b, a], [b, b], [a, b]], np.float64)
    return tex, corners


def paint(img, tex, tex_corners, corners):
    """Draws the texture onto `img` where its corners map to `corners`: only the marker's
    neighbourhood is rendered at SUPER× resolution (whole frames at 8× are 60 MB each)."""
    h, w = img.shape
    reach = np.ptp(corners, axis=0).max() / 2 + 4
    x0, y0 = np.maximum(np.floor(corners.min(axis=0) - reach).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(corners.max(axis=0) + reach).astype(int), [w, h])
    if x1 <= x0 or y1 <= y0:
        return
    dst = (corners - [x0, y0] + 0.5) * SUPER - 0.5
    H = cv2.getPerspectiveTransform(tex_corners.astype(np.float32), dst.astype(np.float32))
    size = ((x1 - x0) * SUPER, (y1 - y0) * SUPER)
    warped = cv2.warpPerspective(tex, H, size, flags=cv2.INTER_LINEAR).astype(np.float32)
    m = cv2.warpPerspective(np.full(tex.shape, 1.0, np.float32), H, size, flags=cv2.INTER_LINEAR)
    roi = cv2.resize(img[y0:y1, x0:x1], size, interpolation=cv2.INTER_NEAREST)
    hi = warped * m + roi * (1.0 - m)
    img[y0:y1, x0:x1] = cv2.resize(hi, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)


def main() -> int:
    req = json.load(open(sys.argv[1]))
    w, h, fps = req["width"], req["height"], req["fps"]
    tex, tex_corners = marker_texture(req["dictionary"], req["marker_id"])
    rng = np.random.default_rng(req["seed"])
    out = cv2.VideoWriter(sys.argv[2], cv2.VideoWriter_fourcc(*"FFV1"), fps, (w, h), isColor=False)
    if not out.isOpened():
        print("cannot write FFV1 video", file=sys.stderr)
        return 1
    for corners in req["frames"]:
        img = np.full((h, w), 110.0, np.float32)
        if corners is not None:
            paint(img, tex, tex_corners, np.array(corners, np.float64))
        if req["blur_px"] > 0:
            img = cv2.GaussianBlur(img, (0, 0), req["blur_px"])
        img = img + rng.normal(0.0, req["noise_grey"], img.shape)
        out.write(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    out.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
