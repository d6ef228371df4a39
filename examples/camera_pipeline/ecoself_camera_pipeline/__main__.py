"""python -m ecoself_camera_pipeline (--device /dev/videoN | --video FILE) --camera-id N
--dictionary DICT_4X4_50 --marker-id K [--iox-root DIR --iox-prefix P ...]

Exit status: 0 after the source ended (a file) or on Ctrl-C; 2 for bad arguments (a marker id
not in the dictionary, an unreadable source); the final line on stdout is a JSON summary.
"""

import argparse
import sys

import cv2

from .detect import MarkerDetector, MarkerError
from .publish import DetectionPublisher
from .report import Report
from .source import SourceError, V4l2Device, VideoFile


def parse(argv):
    ap = argparse.ArgumentParser(prog="python -m ecoself_camera_pipeline", description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--device", help="V4L2 device, e.g. /dev/video0")
    src.add_argument("--video", help="video file, played at its frame rate")
    ap.add_argument("--camera-id", type=int, required=True, help="the camera's index in ecoselfd's cameras file")
    ap.add_argument("--dictionary", default="DICT_4X4_50", help="OpenCV ArUco dictionary")
    ap.add_argument("--marker-id", type=int, required=True, help="the end-effector marker's id")
    ap.add_argument("--start-ns", type=int, help="video: frame 0's exposure mid-point, CLOCK_MONOTONIC ns (default: now)")
    ap.add_argument("--fps", type=float, help="video: frame rate, when the file states none")
    ap.add_argument("--stamp-offset-us", type=float, default=0.0,
                    help="V4L2: added to the buffer timestamp to reach mid-exposure (about -exposure/2)")
    ap.add_argument("--iox-root", default="/run/ecoself/iceoryx2", help="iceoryx2 root path (ecoselfd's [ipc] root_path)")
    ap.add_argument("--iox-prefix", default="ecoself_", help="iceoryx2 file prefix (ecoselfd's [ipc] prefix)")
    ap.add_argument("--report-s", type=float, default=5.0, help="seconds between rate reports on stderr")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse(argv)
    try:
        detector = MarkerDetector(args.dictionary, args.marker_id)
        if args.video is not None:
            source = VideoFile(args.video, args.start_ns, args.fps)
        else:
            source = V4l2Device(args.device, round(args.stamp_offset_us * 1e3))
        publisher = DetectionPublisher(args.iox_root, args.iox_prefix, args.camera_id)
    except (MarkerError, SourceError, ValueError) as e:
        print(f"camera pipeline: {e}", file=sys.stderr)
        return 2
    report = Report(args.camera_id, args.report_s)
    seq = 0
    try:
        while (got := source.read()) is not None:
            frame, stamp = got
            gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
            centre = detector.centre(gray)
            if centre is not None:
                publisher.publish(seq, stamp, args.marker_id, *centre)
            report.frame(centre is not None)
            seq += 1
    except KeyboardInterrupt:
        pass
    print(report.summary(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
