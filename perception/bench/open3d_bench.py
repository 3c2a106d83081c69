#!/usr/bin/env python3
"""The perception pipeline's stages with Open3D, on the bench's scene files.

    OMP_NUM_THREADS=1 python3 perception/bench/open3d_bench.py --models models.json scene.json...

Same stages and parameters as the Rust pipeline (perception/src/pipeline.rs), using Open3D's
own implementations where it has one: workspace crop (numpy), RANSAC plane
(``segment_plane``), plane removal (numpy), voxel grid (``voxel_down_sample``), DBSCAN
(``cluster_dbscan``), colour statistics and gating (numpy, rg chromaticity), point-to-plane ICP
(``registration_icp``) from the same yaw hypotheses, optimal assignment (exhaustive, the scenes
have at most a handful of objects). Scoring is the same symmetry-aware error. Prints one JSON line
per scene and a summary line last, with the same keys as ``perception_bench`` (wall-clock ms;
``cpu_ms`` from ``time.thread_time``). Pinned: open3d-cpu==0.20.0 (needs the libusb-1.0-0 system
package to import). Set OMP_NUM_THREADS=1 for a one-core comparison.
"""

import argparse
import itertools
import json
import math
import os
import statistics
import time

import numpy as np
import open3d as o3d

VOXEL_M = 0.004
PLANE_THRESHOLD_M = 0.005
PLANE_ITERATIONS = 200
OBJECT_MIN_HEIGHT_M = 0.005
WORKSPACE_BELOW_M, WORKSPACE_ABOVE_M, WORKSPACE_EDGE_M = 0.03, 0.30, 0.01
EPS_M, MIN_POINTS, MIN_CLUSTER = 0.008, 4, 20
COLOR_GATE = 0.08
MAX_EXTENT_RATIO = 1.5
YAW_HYPOTHESES = 4
COARSE_CORR_M, COARSE_ITERS = 0.015, 12
FINE_CORR_M, FINE_ITERS = 0.006, 15
INLIER_M = 0.004
L1_T, L1_R = 0.005, math.radians(5.0)
STAGES = ["input", "plane", "segment", "voxel", "cluster", "color", "pose", "total"]

PLY_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8", "uchar": "u1", "uint8": "u1",
             "char": "i1", "int8": "i1", "short": "<i2", "ushort": "<u2", "int": "<i4", "uint": "<u4"}


def read_ply(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header") + len(b"end_header")
    end += 2 if data[end:end + 2] == b"\r\n" else 1
    header = data[:end].decode().splitlines()
    assert "format binary_little_endian 1.0" in header, "binary little-endian PLY expected"
    props, count, in_vertex = [], 0, False
    for line in header:
        t = line.split()
        if t[:1] == ["element"]:
            in_vertex = t[1] == "vertex"
            if in_vertex:
                count = int(t[2])
        elif t[:1] == ["property"] and in_vertex:
            props.append((t[2], PLY_TYPES[t[1]]))
    return np.frombuffer(data, dtype=np.dtype(props), count=count, offset=end)


def chroma(rgb):
    s = rgb.sum(axis=1, keepdims=True).astype(np.float64)
    ok = s[:, 0] >= 30
    return rgb[ok, :2] / s[ok], ok


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def principal_yaw(xy):
    c = np.cov((xy - xy.mean(axis=0)).T)
    w, v = np.linalg.eigh(c)
    a = v[:, np.argmax(w)]
    return math.atan2(a[1], a[0])


def rotation_error(est, truth, sym):
    best = math.inf
    for s in sym["rotations"]:
        t = truth @ s
        if sym["axis"] is not None:
            a = sym["axis"]
            ang = math.acos(max(-1.0, min(1.0, float((t @ a) @ (est @ a)))))
        else:
            r = t.T @ est
            ang = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))
        best = min(best, ang)
    return best


def load_models(path):
    with open(path) as f:
        raw = json.load(f)
    raw = raw.get("models", raw) if isinstance(raw.get("models"), dict) else raw
    models = {}
    base = os.path.dirname(path)
    for mid, e in sorted(raw.items()):
        v = read_ply(os.path.join(base, e["file"]))
        pts = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        pcd.normals = o3d.utility.Vector3dVector(np.stack([v["nx"], v["ny"], v["nz"]], axis=1).astype(np.float64))
        rots = [np.array(r, dtype=float) for r in e.get("symmetry_rotations", [])] or [np.eye(3)]
        axis = e.get("continuous_symmetry_axis")
        fold = None if axis is not None and abs(axis[2]) > 0.999 else max(1, sum(1 for r in rots if np.allclose(r @ [0, 0, 1], [0, 0, 1])))
        col = np.array(e["color"], dtype=float)
        if np.any(col % 1 != 0):
            col = col * 255.0
        s = col.sum()
        models[mid] = {
            "pcd": pcd, "pts": pts, "z_min": pts[:, 2].min(), "r_xy": np.linalg.norm(pts[:, :2], axis=1).max(),
            "radius": np.linalg.norm(pts, axis=1).max(), "yaw0": principal_yaw(pts[:, :2]),
            "chroma": col[:2] / s, "fold": fold,
            "sym": {"rotations": rots, "axis": None if axis is None else np.array(axis, dtype=float)},
        }
    return models


def icp(cluster_pcd, model, init_world_from_model, corr, iters):
    # Source: the cluster (world); target: the model (model frame) → model_from_world.
    init = np.linalg.inv(init_world_from_model)
    r = o3d.pipelines.registration.registration_icp(
        cluster_pcd, model["pcd"], corr, init,
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iters))
    return r


def score_icp(cluster_pcd, model, model_from_world):
    e = o3d.pipelines.registration.evaluate_registration(cluster_pcd, model["pcd"], INLIER_M, model_from_world)
    return e.fitness, e.inlier_rmse


def estimate_pose(cluster_pts, model, camera):
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cluster_pts))
    c = cluster_pts.mean(axis=0)
    away = c[:2] - camera[:2]
    away = away / (np.linalg.norm(away) + 1e-12)
    center = np.array([c[0] + away[0] * 0.4 * model["r_xy"], c[1] + away[1] * 0.4 * model["r_xy"], 0.0])
    fold = model["fold"]
    k = 1 if fold is None else max(2, -(-YAW_HYPOTHESES // fold))
    period = 2 * math.pi / (fold or 1)
    yaw0 = principal_yaw(cluster_pts[:, :2]) - model["yaw0"]
    ranked = []
    for i in range(k):
        t = np.eye(4)
        t[:3, :3] = rot_z(yaw0 + period * i / k)
        t[:3, 3] = center
        t[2, 3] = TABLE_Z[0] - model["z_min"]
        r = icp(pcd, model, t, COARSE_CORR_M, COARSE_ITERS)
        f, rmse = score_icp(pcd, model, r.transformation)
        ranked.append((f * (1 - 0.5 * min(1.0, rmse / INLIER_M)), r.transformation))
    ranked.sort(key=lambda x: -x[0])
    best = None
    for s, tr in ranked[:2]:
        r = o3d.pipelines.registration.registration_icp(
            pcd, model["pcd"], FINE_CORR_M, tr, o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=FINE_ITERS))
        f, rmse = score_icp(pcd, model, r.transformation)
        sc = f * (1 - 0.5 * min(1.0, rmse / INLIER_M))
        if best is None or sc > best[0]:
            best = (sc, f, rmse, np.linalg.inv(r.transformation))
    return best


TABLE_Z = [0.0]


def run_scene(scene, cloud_cam, models):
    tm = {}
    t_all = time.perf_counter()
    c_all = time.thread_time()

    def mark(name, t0, c0):
        tm[name] = ((time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3)

    t0, c0 = time.perf_counter(), time.thread_time()
    xyz, rgb = cloud_cam
    finite = np.isfinite(xyz).all(axis=1)
    T = np.array(scene["T_world_camera"], dtype=np.float64)
    w = xyz[finite].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    col = rgb[finite]
    top = scene["table"]["top_z_world"]
    TABLE_Z[0] = top
    cx, cy = scene["table"].get("center_xy_world", [0.0, 0.0])
    hx, hy = scene["table"]["size"][0] / 2 - WORKSPACE_EDGE_M, scene["table"]["size"][1] / 2 - WORKSPACE_EDGE_M
    m = (np.abs(w[:, 0] - cx) <= hx) & (np.abs(w[:, 1] - cy) <= hy) & (w[:, 2] >= top - WORKSPACE_BELOW_M) & (w[:, 2] <= top + WORKSPACE_ABOVE_M)
    w, col = w[m], col[m]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(w))
    mark("input", t0, c0)

    t0, c0 = time.perf_counter(), time.thread_time()
    plane, _ = pcd.segment_plane(PLANE_THRESHOLD_M, 3, PLANE_ITERATIONS)
    n = np.array(plane[:3])
    d = plane[3]
    if n[2] < 0:
        n, d = -n, -d
    mark("plane", t0, c0)

    t0, c0 = time.perf_counter(), time.thread_time()
    h = w @ n + d
    keep = (h > OBJECT_MIN_HEIGHT_M) & (h <= WORKSPACE_ABOVE_M)
    above = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(w[keep]))
    above.colors = o3d.utility.Vector3dVector(col[keep].astype(np.float64) / 255.0)
    mark("segment", t0, c0)

    t0, c0 = time.perf_counter(), time.thread_time()
    vox = above.voxel_down_sample(VOXEL_M)
    mark("voxel", t0, c0)

    t0, c0 = time.perf_counter(), time.thread_time()
    labels = np.asarray(vox.cluster_dbscan(EPS_M, MIN_POINTS, print_progress=False))
    mark("cluster", t0, c0)

    t0, c0 = time.perf_counter(), time.thread_time()
    vp = np.asarray(vox.points)
    vc = (np.asarray(vox.colors) * 255.0).round()
    clusters = []
    for lab in range(labels.max() + 1 if labels.size else 0):
        idx = np.nonzero(labels == lab)[0]
        if idx.size < MIN_CLUSTER:
            continue
        ch, _ = chroma(vc[idx])
        clusters.append((vp[idx], ch.mean(axis=0) if len(ch) else np.array([9.0, 9.0])))
    gated = []
    for ci, (pts, ch) in enumerate(clusters):
        extent = np.linalg.norm(pts - pts.mean(axis=0), axis=1).max()
        for mid, mdl in models.items():
            cd = float(np.linalg.norm(ch - mdl["chroma"]))
            if cd <= COLOR_GATE and extent <= MAX_EXTENT_RATIO * mdl["radius"] + VOXEL_M:
                gated.append((ci, mid, cd))
    mark("color", t0, c0)

    t0, c0 = time.perf_counter(), time.thread_time()
    camera = T[:3, 3]
    fits = {}
    for ci, mid, cd in gated:
        best = estimate_pose(clusters[ci][0], models[mid], camera)
        if best is not None:
            _, f, rmse, pose = best
            fits[(ci, mid)] = (cd / COLOR_GATE + 2 * (1 - f) + min(2.0, rmse / INLIER_M), f, rmse, pose)
    # Optimal assignment (exhaustive over the few candidate pairs).
    pairs = list(fits.keys())
    best_set, best_cost = [], 0.0
    for r in range(min(len(clusters), len(models)), 0, -1):
        found = False
        for combo in itertools.combinations(pairs, r):
            if len({p[0] for p in combo}) < r or len({p[1] for p in combo}) < r:
                continue
            cost = sum(fits[p][0] for p in combo)
            if not found or cost < best_cost:
                best_set, best_cost, found = list(combo), cost, True
        if found:
            break
    result = {}
    for ci, mid in best_set:
        _, f, rmse, pose = fits[(ci, mid)]
        if f >= 0.75:
            result[mid] = (pose, f, rmse)
    mark("pose", t0, c0)
    tm["total"] = ((time.perf_counter() - t_all) * 1e3, (time.thread_time() - c_all) * 1e3)
    return result, tm


def quat_to_matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", required=True)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("scenes", nargs="+")
    a = ap.parse_args()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    models = load_models(a.models)
    per_scene_wall, per_scene_cpu, t_err, r_err = [], [], [], []
    n_vis = n_ok = 0
    for path in a.scenes:
        with open(path) as f:
            scene = json.load(f)
        v = read_ply(os.path.join(os.path.dirname(path), scene["files"]["ply"]))
        xyz = np.stack([v["x"], v["y"], v["z"]], axis=1)
        rgb = np.stack([v["red"], v["green"], v["blue"]], axis=1)
        runs = [run_scene(scene, (xyz, rgb), models) for _ in range(max(1, a.repeat))]
        result = runs[-1][0]
        wall = {s: statistics.median(r[1][s][0] for r in runs) for s in STAGES}
        cpu = {s: statistics.median(r[1][s][1] for r in runs) for s in STAGES}
        per_scene_wall.append(wall)
        per_scene_cpu.append(cpu)
        objs = []
        for o in scene["objects"]:
            occluded = o.get("visible_fraction") is not None and o["visible_fraction"] < 0.5
            gt_r = quat_to_matrix(o["quaternion_xyzw_world"])
            te = re = None
            if o["model_id"] in result:
                pose, f, rmse = result[o["model_id"]]
                te = float(np.linalg.norm(pose[:3, 3] - np.array(o["position_world"])))
                re = rotation_error(pose[:3, :3], gt_r, models[o["model_id"]]["sym"])
                t_err.append(te)
                r_err.append(math.degrees(re))
            ok = te is not None and te <= L1_T and re <= L1_R
            if not occluded:
                n_vis += 1
                n_ok += ok
            objs.append({"model_id": o["model_id"], "translation_error_m": te,
                         "rotation_error_deg": None if re is None else math.degrees(re), "within_l1": ok})
        print(json.dumps({"scene": path, "ms": {f"{s}_ms": round(wall[s], 3) for s in STAGES},
                          "cpu_ms": {f"{s}_ms": round(cpu[s], 3) for s in STAGES}, "objects": objs}))

    def med(rows, s):
        return round(statistics.median(r[s] for r in rows), 3)

    print(json.dumps({
        "summary": True, "implementation": "open3d " + o3d.__version__, "scenes": len(a.scenes), "repeat": a.repeat,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "median_ms": {f"{s}_ms": med(per_scene_wall, s) for s in STAGES},
        "median_cpu_ms": {f"{s}_ms": med(per_scene_cpu, s) for s in STAGES},
        "max_total_ms": round(max(r["total"] for r in per_scene_wall), 3),
        "non_occluded_objects": n_vis, "within_l1_fraction": round(n_ok / n_vis, 4) if n_vis else 0.0,
        "median_translation_error_m": round(statistics.median(t_err), 5) if t_err else None,
        "max_translation_error_m": round(max(t_err), 5) if t_err else None,
        "median_rotation_error_deg": round(statistics.median(r_err), 3) if r_err else None,
        "max_rotation_error_deg": round(max(r_err), 3) if r_err else None,
    }))


if __name__ == "__main__":
    main()
