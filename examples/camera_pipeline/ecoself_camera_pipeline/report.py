"""What the pipeline prints: its rate and its rejects, every few seconds and at the end."""

import json
import sys
import time


class Report:
    """Counts frames, published detections and frames without the marker."""

    def __init__(self, camera_id: int, every_s: float):
        self.camera_id = camera_id
        self.frames = 0
        self.published = 0
        self.without_marker = 0
        self._every_s = every_s
        self._t0 = self._last = time.monotonic()
        self._frames_at_last = 0

    def frame(self, found: bool):
        self.frames += 1
        if found:
            self.published += 1
        else:
            self.without_marker += 1
        now = time.monotonic()
        if now - self._last >= self._every_s:
            rate = (self.frames - self._frames_at_last) / (now - self._last)
            print(
                f"camera {self.camera_id}: {rate:.1f} frames/s, {self.frames} frames, "
                f"{self.published} published, {self.without_marker} without the marker",
                file=sys.stderr,
                flush=True,
            )
            self._last, self._frames_at_last = now, self.frames

    def summary(self) -> str:
        """One JSON line: the counts and the mean frame rate."""
        seconds = time.monotonic() - self._t0
        return json.dumps(
            {
                "camera_id": self.camera_id,
                "frames": self.frames,
                "published": self.published,
                "without_marker": self.without_marker,
                "seconds": round(seconds, 3),
                "rate_hz": round(self.frames / seconds, 2) if seconds > 0 else 0.0,
            }
        )
