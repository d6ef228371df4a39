"""Frames with their capture stamps: exposure mid-point, CLOCK_MONOTONIC nanoseconds."""

import sys
import time

import cv2


class SourceError(RuntimeError):
    """A device or file that gives no frames."""


class VideoFile:
    """A video file played as a camera at its frame rate.

    A file carries no capture times, so frame k is stamped `start_ns + round(k·10⁹/fps)`:
    `start_ns` is frame 0's exposure mid-point (default: when the file is opened), `fps` the
    container's rate (or `--fps`). Frames are released no earlier than their stamp, so a
    daemon watching the clock sees a live camera, never a frame from the future.
    """

    def __init__(self, path: str, start_ns, fps):
        self._cap = cv2.VideoCapture(path)
        if not self._cap.isOpened():
            raise SourceError(f"--video {path}: cannot open (not a video OpenCV can read)")
        self.fps = fps or self._cap.get(cv2.CAP_PROP_FPS)
        if not self.fps or self.fps <= 0:
            raise SourceError(f"--video {path}: the file states no frame rate; give --fps")
        self._start_ns = time.monotonic_ns() if start_ns is None else start_ns
        self._k = 0

    def read(self):
        """(frame, stamp_ns), or None at the end."""
        ok, frame = self._cap.read()
        if not ok:
            return None
        stamp = self._start_ns + round(self._k * 1e9 / self.fps)
        self._k += 1
        wait = (stamp - time.monotonic_ns()) * 1e-9
        if wait > 0:
            time.sleep(wait)
        return frame, stamp


class V4l2Device:
    """A V4L2 camera (OpenCV's V4L2 backend).

    The stamp is the driver's buffer timestamp, which V4L2 takes from CLOCK_MONOTONIC
    (V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC; OpenCV returns it as CAP_PROP_POS_MSEC, in
    microseconds of precision), plus `offset_ns`: most drivers stamp when the frame starts to
    arrive (uvcvideo: its first USB packet), that is after the exposure, so the offset is
    about minus half the exposure time. A constant error left in it is the camera-to-encoder
    latency the daemon estimates (`DaemonStatus.camera_latency_ns`). A driver that gives no
    timestamp is stamped with the clock when the frame is returned, plus the offset, and
    said so once.
    """

    def __init__(self, device: str, offset_ns: int):
        number = device[len("/dev/video"):]
        # OpenCV's V4L2 backend opens /dev/videoN by its index, any other path by name.
        source = int(number) if device.startswith("/dev/video") and number.isdigit() else device
        self._cap = cv2.VideoCapture(source, cv2.CAP_V4L2)
        if not self._cap.isOpened():
            raise SourceError(f"--device {device}: cannot open with V4L2")
        self.fps = self._cap.get(cv2.CAP_PROP_FPS)
        self._offset_ns = offset_ns
        self._warned = False

    def read(self):
        ok, frame = self._cap.read()
        now = time.monotonic_ns()
        if not ok:
            return None
        ms = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        if ms > 0:
            return frame, round(ms * 1e6) + self._offset_ns
        if not self._warned:
            print("camera pipeline: the driver gives no buffer timestamps; stamping on return", file=sys.stderr)
            self._warned = True
        return frame, now + self._offset_ns
