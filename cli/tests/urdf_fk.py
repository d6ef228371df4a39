"""Checks an exported URDF with an independent URDF library (yourdfpy), for cli/tests/urdf.rs.

usage: urdf_fk.py ROBOT.urdf SAMPLES.csv PREDICTIONS.csv CAMERAS.json BASE TOOL CAM_FRAMES

- joint positions from the motor readings q through the file's own ros2_control
  SimpleTransmissions (joint = q / mechanical_reduction + offset), parsed here;
- yourdfpy's forward kinematics of TOOL in BASE (m -> mm) against `ecoself predict`'s x,y,z;
- each camera's optical frame (CAM_FRAMES, comma separated) from yourdfpy: the end-effector
  projected through it with the intrinsics equals the projection through the cameras JSON's
  R, t (1e-9 px), and `ecoself predict`'s pixels (printed to 1e-6 px).

Prints one JSON line of the worst differences; exits 1 on a failed check.
"""

import csv
import json
import sys
import xml.etree.ElementTree as ET

import numpy as np
import yourdfpy


def transmissions(path):
    """(joint name, mechanical_reduction, offset) of the <ros2_control> SimpleTransmissions,
    in file order, which is the chain's (motor reading q1 drives the first)."""
    out = []
    for t in ET.parse(path).getroot().iter("transmission"):
        assert t.findtext("plugin").strip() == "transmission_interface/SimpleTransmission"
        j = t.find("joint")
        out.append((j.get("name"), float(j.findtext("mechanical_reduction")), float(j.findtext("offset"))))
    return out


def project(cam, x_cam):
    """The cameras JSON's camera model (docs/formats.md: OpenCV's plumb bob with skew; p1, p2,
    k3 are 0 where the file has none), from a camera-frame point."""
    x, y = x_cam[0] / x_cam[2], x_cam[1] / x_cam[2]
    r2 = x * x + y * y
    k1, k2, k3 = cam["k1"], cam["k2"], cam.get("k3", 0.0)
    p1, p2 = cam.get("p1", 0.0), cam.get("p2", 0.0)
    f = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * f + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.array([cam["fx"] * xd + cam["skew"] * yd + cam["cx"], cam["fy"] * yd + cam["cy"]])


def main():
    urdf_path, samples_path, pred_path, cameras_path, base, tool, cam_frames = sys.argv[1:8]
    robot = yourdfpy.URDF.load(urdf_path, load_meshes=False, build_collision_scene_graph=False)
    trans = transmissions(urdf_path)
    joints = robot.actuated_joint_names
    assert sorted(joints) == sorted(t[0] for t in trans), (joints, trans)
    with open(samples_path) as f:
        rows = list(csv.DictReader(f))
    with open(pred_path) as f:
        preds = list(csv.DictReader(f))
    cameras = json.load(open(cameras_path))["cameras"]
    frames = cam_frames.split(",") if cam_frames else []
    assert len(frames) == len(cameras)
    worst_mm = worst_px_json = worst_px_predict = 0.0
    compared_px = 0
    for row, pred in zip(rows, preds, strict=True):
        cfg = {}
        for k, (name, reduction, offset) in enumerate(trans):
            cfg[name] = float(row[f"q{k + 1}"]) / reduction + offset
        robot.update_cfg(cfg)
        tip = robot.get_transform(tool, base)[:3, 3] * 1000.0
        expected = np.array([float(pred[c]) for c in "xyz"])
        worst_mm = max(worst_mm, float(np.max(np.abs(tip - expected))))
        for c, (cam, frame) in enumerate(zip(cameras, frames)):
            t_opt = robot.get_transform(frame, base)  # optical frame in base, metres
            x_cam_urdf = t_opt[:3, :3].T @ (tip / 1000.0 - t_opt[:3, 3]) * 1000.0
            R = np.array(cam["R"]).reshape(3, 3)
            x_cam_json = R @ tip + np.array(cam["t"])
            if x_cam_json[2] <= 0:
                continue
            via_urdf, via_json = project(cam, x_cam_urdf), project(cam, x_cam_json)
            worst_px_json = max(worst_px_json, float(np.max(np.abs(via_urdf - via_json))))
            u, v = pred[f"u{c + 1}"], pred[f"v{c + 1}"]
            if u != "":
                compared_px += 1
                worst_px_predict = max(worst_px_predict, float(np.max(np.abs(via_urdf - [float(u), float(v)]))))
    report = {
        "samples": len(rows),
        "worst_mm": worst_mm,
        "worst_px_urdf_vs_json": worst_px_json,
        "worst_px_urdf_vs_predict": worst_px_predict,
        "pixels_compared": compared_px,
    }
    print(json.dumps(report))
    ok = worst_mm < 1e-9 and worst_px_json < 1e-9 and worst_px_predict < 1e-5 and len(rows) > 0
    ok = ok and (compared_px > 0 or not cameras)
    sys.exit(0 if ok else 1)


main()
