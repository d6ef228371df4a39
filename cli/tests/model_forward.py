"""An independent reading of a model file (docs/formats.md, "Model JSON"): the end-effector
of every row of a samples CSV, from the documented joint model alone (DH links with Hayati's
beta, the encoder offset and gear, backlash against the approach columns, compliance under
the gravity torque of `loads`), printed as x,y,z per row. Plain Python, no ecoself code.

usage: python3 model_forward.py MODEL.json SAMPLES.csv
"""
import csv
import json
import math
import sys

G0 = 9.80665


def mat(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def rz(t):
    c, s = math.cos(t), math.sin(t)
    return [[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]


def rx(t):
    c, s = math.cos(t), math.sin(t)
    return [[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]]


def ry(t):
    c, s = math.cos(t), math.sin(t)
    return [[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]]


def trans(x, y, z):
    return [[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, z], [0, 0, 0, 1]]


def apply(m, p):
    return [sum(m[i][k] * p[k] for k in range(3)) + m[i][3] for i in range(3)]


def chain(model, thetas):
    """The frames before each joint's rotation and the end-effector."""
    r, t = model["base"]["R"], model["base"]["t"]
    a = [[r[0], r[1], r[2], t[0]], [r[3], r[4], r[5], t[1]], [r[6], r[7], r[8], t[2]], [0, 0, 0, 1]]
    frames = []
    for j, theta in zip(model["joints"], thetas):
        frames.append(a)
        link = mat(mat(mat(mat(rz(theta), trans(0, 0, j["d"])), trans(j["r"], 0, 0)), rx(j["alpha"])), ry(j.get("beta", 0.0)))
        a = mat(a, link)
    return frames, apply(a, model["tool"])


def torques(model, frames, tool):
    loads = model["loads"]
    n = len(frames)
    origin = [[f[i][3] for i in range(3)] for f in frames]
    ends = origin[1:] + [tool]
    masses = [([(o + e) / 2 for o, e in zip(origin[k], ends[k])], loads["link_masses"][k]) for k in range(n)]
    masses.append((tool, loads["tool_mass"]))
    w = [G0 * d for d in loads["down"]]
    out = []
    for j in range(n):
        z = [frames[j][i][2] for i in range(3)]
        tau = 0.0
        for c, m in masses[j:]:
            l = [(c[i] - origin[j][i]) * 1e-3 for i in range(3)]
            f = [m * wi for wi in w]
            cross = [l[1] * f[2] - l[2] * f[1], l[2] * f[0] - l[0] * f[2], l[0] * f[1] - l[1] * f[0]]
            tau += sum(zi * ci for zi, ci in zip(z, cross))
        out.append(tau)
    return out


def main():
    model = json.load(open(sys.argv[1]))
    joints = model["joints"]
    n = len(joints)
    for row in csv.DictReader(open(sys.argv[2])):
        q = [float(row[f"q{k + 1}"]) for k in range(n)]
        side = [int(row.get(f"approach{k + 1}", 0) or 0) for k in range(n)]
        thetas = []
        for j, qk, s in zip(joints, q, side):
            theta = (qk - j["offset"]) / j["gear"]
            theta -= s * math.copysign(1.0, j["gear"]) * j.get("backlash", 0.0) / 2
            thetas.append(theta)
        if "loads" in model:
            frames, tool = chain(model, thetas)
            tau = torques(model, frames, tool)
            thetas = [t + j["compliance"] * tk for t, j, tk in zip(thetas, joints, tau)]
        _, e = chain(model, thetas)
        print(",".join(f"{v:.9f}" for v in e))


main()
