"""ecoself's reference camera pipeline: finds the end-effector's ArUco marker in every frame of
a V4L2 camera or a video file, stamps the frame at its exposure mid-point in CLOCK_MONOTONIC and
publishes the marker centre to ecoselfd as `ecoself::CameraDetections` over iceoryx2.

Run it as `python -m ecoself_camera_pipeline --help` (README.md).
"""
