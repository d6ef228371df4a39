"""The marker's centre in one frame, to a fraction of a pixel."""

import cv2
import numpy as np


class MarkerError(ValueError):
    """A dictionary or marker id the detector cannot look for."""


def dictionary(name: str):
    """OpenCV's predefined dictionary `name` (e.g. DICT_4X4_50)."""
    code = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(code, int):
        known = ", ".join(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise MarkerError(f"--dictionary {name}: not an OpenCV ArUco dictionary (one of {known})")
    return cv2.aruco.getPredefinedDictionary(code)


class MarkerDetector:
    """Finds marker `marker_id` of `dictionary_name`.

    The corners come from ArUco's detector refined by cornerSubPix (the detector's
    CORNER_REFINE_SUBPIX): a blurred, noisy corner is located to a few hundredths of a pixel,
    where the contour's polygon alone is off by tenths. The centre is the intersection of the
    refined diagonals, which a perspective view maps to the image of the square's centre
    exactly (the mean of the corners is not: it drifts toward the nearer edge).
    """

    def __init__(self, dictionary_name: str, marker_id: int):
        d = dictionary(dictionary_name)
        size = d.bytesList.shape[0]
        if not 0 <= marker_id < size:
            raise MarkerError(f"--marker-id {marker_id}: not in {dictionary_name} (ids 0..{size - 1})")
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 5
        params.cornerRefinementMaxIterations = 100
        params.cornerRefinementMinAccuracy = 0.001
        self.marker_id = marker_id
        self._detector = cv2.aruco.ArucoDetector(d, params)

    def centre(self, gray: np.ndarray):
        """(u, v) of the marker centre in OpenCV's pixel-centre convention, or None when the
        marker is not in the frame exactly once."""
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None:
            return None
        found = [c.reshape(4, 2) for c, i in zip(corners, ids.ravel()) if i == self.marker_id]
        if len(found) != 1:
            return None
        return diagonal_intersection(found[0].astype(np.float64))


def diagonal_intersection(c: np.ndarray):
    """Intersection of the lines c0–c2 and c1–c3, or None for a degenerate quadrilateral."""
    d1, d2 = c[2] - c[0], c[3] - c[1]
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-9:
        return None
    w = c[1] - c[0]
    s = (w[0] * d2[1] - w[1] * d2[0]) / den
    p = c[0] + s * d1
    return float(p[0]), float(p[1])
