"""OpenCV (and PyYAML) as the second party of ecoself's camera-model tests.

Subcommands, each reading a JSON request file and printing a JSON answer on stdout:
  project      cv2.projectPoints and cv2.undistortPointsIter on ecoself's cameras and points
  stereo       cv2.calibrateCamera per camera, then cv2.stereoCalibrate, on given corners
  write-files  an OpenCV FileStorage camera file and a Kalibr camchain (PyYAML) for cameras
  read-files   the same files read back with cv2.FileStorage and PyYAML
Camera dicts are ecoself's cameras JSON entries (fx fy skew cx cy k1 k2 p1 p2 k3 R t).
"""
import json
import sys

import cv2
import numpy as np
import yaml


def k_matrix(c):
    return np.array([[c["fx"], c["skew"], c["cx"]], [0.0, c["fy"], c["cy"]], [0.0, 0.0, 1.0]])


def dist(c):
    return np.array([c["k1"], c["k2"], c["p1"], c["p2"], c["k3"]])


def project(req):
    out = []
    for case in req["cases"]:
        c = case["camera"]
        pts = np.array(case["points"], dtype=np.float64).reshape(-1, 1, 3)
        px, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), k_matrix(c), dist(c))
        image = np.array(case["pixels"], dtype=np.float64).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-300)
        und = cv2.undistortPointsIter(image, k_matrix(c), dist(c), None, None, criteria)
        out.append({"pixels": px.reshape(-1, 2).tolist(), "normalized": und.reshape(-1, 2).tolist()})
    return {"cases": out}


def stereo(req):
    size = tuple(req["image_size"])
    views = req["views"]  # each: {"object": [[x,y,z]...], "image": [[[u,v]...] per camera], "ids": [...] per camera}
    n_cam = req["cameras"]
    flags = 0  # estimates fx, fy, cx, cy, k1, k2, p1, p2, k3 (OpenCV's default model)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    ks, ds = [], []
    for cam in range(n_cam):
        obj, img = [], []
        for v in views:
            ids = v["ids"][cam]
            if len(ids) >= 6:
                obj.append(np.array([v["object"][i] for i in ids], dtype=np.float32))
                img.append(np.array(v["image"][cam], dtype=np.float32))
        _, k, d, _, _ = cv2.calibrateCamera(obj, img, size, None, None, flags=flags, criteria=criteria)
        ks.append(k)
        ds.append(d)
    obj, i1, i2 = [], [], []
    for v in views:
        common = sorted(set(v["ids"][0]) & set(v["ids"][1]))
        if len(common) < 6:
            continue
        pos = [{i: n for n, i in enumerate(v["ids"][c])} for c in range(2)]
        obj.append(np.array([v["object"][i] for i in common], dtype=np.float32))
        i1.append(np.array([v["image"][0][pos[0][i]] for i in common], dtype=np.float32))
        i2.append(np.array([v["image"][1][pos[1][i]] for i in common], dtype=np.float32))
    rms, k1, d1, k2, d2, r, t, _, _ = cv2.stereoCalibrate(
        obj, i1, i2, ks[0], ds[0], ks[1], ds[1], size, flags=cv2.CALIB_USE_INTRINSIC_GUESS, criteria=criteria
    )
    cams = []
    for k, d, rot, tr in [(k1, d1, np.eye(3), np.zeros(3)), (k2, d2, r, t.reshape(3))]:
        d = d.reshape(-1)
        cams.append({
            "fx": k[0, 0], "fy": k[1, 1], "skew": k[0, 1], "cx": k[0, 2], "cy": k[1, 2],
            "k1": d[0], "k2": d[1], "p1": d[2], "p2": d[3], "k3": d[4],
            "R": rot.reshape(-1).tolist(), "t": tr.tolist(),
        })
    return {"rms": rms, "cameras": cams}


def write_files(req):
    cams = req["cameras"]
    for c, path in zip(cams, req["opencv"]):
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", c["width"])
        fs.write("image_height", c["height"])
        fs.write("camera_matrix", k_matrix(c))
        fs.write("distortion_coefficients", dist(c).reshape(5, 1))
        fs.write("R", np.array(c["R"]).reshape(3, 3))
        fs.write("T", np.array(c["t"]).reshape(3, 1))
        fs.release()
    chain = {}
    for n, c in enumerate(cams):
        entry = {
            "camera_model": "pinhole",
            "intrinsics": [c["fx"], c["fy"], c["cx"], c["cy"]],
            "distortion_model": "radtan",
            "distortion_coeffs": [c["k1"], c["k2"], c["p1"], c["p2"]],
            "resolution": [c["width"], c["height"]],
            "rostopic": "/cam%d/image_raw" % n,
            "cam_overlaps": [m for m in range(len(cams)) if m != n],
        }
        if n > 0:
            entry["T_cn_cnm1"] = relative(cams[n - 1], c).tolist()
        chain["cam%d" % n] = entry
    with open(req["kalibr"], "w") as f:
        # Kalibr's own style: flow lists inside block mappings.
        yaml.safe_dump(chain, f, default_flow_style=None)
    with open(req["kalibr_block"], "w") as f:
        yaml.safe_dump(chain, f, default_flow_style=False)
    return {"kalibr": chain}


def relative(prev, cam):
    """T_cn_cnm1: camera `cam` from camera `prev`, translation in metres."""
    rp, rc = np.array(prev["R"]).reshape(3, 3), np.array(cam["R"]).reshape(3, 3)
    rot = rc @ rp.T
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = (np.array(cam["t"]) - rot @ np.array(prev["t"])) / 1000.0
    return t


def read_files(req):
    opencv = []
    for path in req["opencv"]:
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
        opencv.append({
            "width": int(fs.getNode("image_width").real()), "height": int(fs.getNode("image_height").real()),
            "K": fs.getNode("camera_matrix").mat().reshape(-1).tolist(),
            "D": fs.getNode("distortion_coefficients").mat().reshape(-1).tolist(),
            "R": fs.getNode("R").mat().reshape(-1).tolist(),
            "T": fs.getNode("T").mat().reshape(-1).tolist(),
        })
        fs.release()
    with open(req["kalibr"]) as f:
        chain = yaml.safe_load(f)
    return {"opencv": opencv, "kalibr": chain}


if __name__ == "__main__":
    command, path = sys.argv[1], sys.argv[2]
    with open(path) as f:
        request = json.load(f)
    answer = {"project": project, "stereo": stereo, "write-files": write_files, "read-files": read_files}[command](request)
    json.dump(answer, sys.stdout, default=float)
