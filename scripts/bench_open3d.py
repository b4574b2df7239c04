#!/usr/bin/env python3
"""Open3D peer of benches/geometry.rs: the same stages, parameters and scenes, timed in Open3D.

Stages (same as the Rust benchmark):
  cheezit, floor: deprojection of the 640x480 depth image, 5 mm voxel filter, RANSAC plane
                  (1 cm, 3 points, at most 1000 iterations, probability 0.999999) on the voxelized
                  cloud, DBSCAN (eps 3.5 mm, min_points 30) on the full-resolution points more than
                  1 cm off that plane.
  tote:           the seed-1 frame: deprojection, then for each of the 8 instance masks: select the
                  mask's points, DBSCAN (eps 3.5 mm, min_points 30), keep the largest cluster, fit an
                  oriented box (PCA box and Open3D's minimal box, timed separately).

Usage:
  python3 scripts/bench_open3d.py [--threads 2] [--repeat 15] [--shared /work/shared]

Open3D is imported from the running interpreter; when it is missing, the script makes a virtual
environment under /tmp/pickcell-open3d-venv, installs open3d 0.20 there with pip and runs itself
again with it. Open3D's wheel needs libusb-1.0 (Debian: apt-get install libusb-1.0-0).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

VENV = "/tmp/pickcell-open3d-venv"
LEAF_M = 0.005
PLANE_T = 0.01
EPS_M = 0.0035
MIN_POINTS = 30


def ensure_open3d():
    try:
        import open3d  # noqa: F401
        return
    except ImportError:
        pass
    if os.environ.get("PICKCELL_O3D_BOOTSTRAPPED"):
        sys.exit("open3d is still not importable inside " + VENV)
    py = os.path.join(VENV, "bin", "python")
    if not os.path.exists(py):
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
    subprocess.check_call([py, "-m", "pip", "install", "-q", "open3d==0.20.*"])
    env = dict(os.environ, PICKCELL_O3D_BOOTSTRAPPED="1")
    os.execve(py, [py] + sys.argv, env)


def timed(fn, repeat):
    fn()  # warm-up
    samples = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t) * 1e3)
    return {"median_ms": statistics.median(samples), "min_ms": min(samples)}


def load_scene(o3d, np, folder):
    with open(os.path.join(folder, "camera.json")) as f:
        cam = json.load(f)
    depth = np.asarray(o3d.io.read_image(os.path.join(folder, "depth.png")))
    if depth.dtype != np.uint16:
        sys.exit(f"{folder}/depth.png: expected 16-bit depth, got {depth.dtype}")
    intr = o3d.camera.PinholeCameraIntrinsic(
        cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"]
    )
    return cam, depth, intr


def deproject(o3d, depth_img, intr, scale_m, organized=False):
    return o3d.geometry.PointCloud.create_from_depth_image(
        depth_img,
        intr,
        depth_scale=1.0 / scale_m,
        depth_trunc=1e6,
        project_valid_depth_only=not organized,
    )


def segment_plane(pcd):
    try:
        return pcd.segment_plane(PLANE_T, 3, 1000, probability=0.999999)
    except TypeError:  # older Open3D without the probability argument
        return pcd.segment_plane(PLANE_T, 3, 1000)


def scene_stages(o3d, np, folder, repeat):
    cam, depth, intr = load_scene(o3d, np, folder)
    depth_img = o3d.geometry.Image(depth)
    scale = cam["depth_scale_m"]
    pcd = deproject(o3d, depth_img, intr, scale)
    down = pcd.voxel_down_sample(LEAF_M)
    (a, b, c, d), inliers = segment_plane(down)
    pts = np.asarray(pcd.points)
    off_idx = np.nonzero(np.abs(pts @ np.array([a, b, c]) + d) > PLANE_T)[0]
    off = pcd.select_by_index(off_idx)
    info = {
        "valid_points": len(pts),
        "voxels": len(down.points),
        "plane_inliers": len(inliers),
        "off_plane_points": len(off_idx),
    }
    res = {
        "deproject": timed(lambda: deproject(o3d, depth_img, intr, scale), repeat),
        "voxel_5mm": timed(lambda: pcd.voxel_down_sample(LEAF_M), repeat),
        "plane_ransac": timed(lambda: segment_plane(down), repeat),
        "dbscan_off_plane": timed(lambda: off.cluster_dbscan(EPS_M, MIN_POINTS), max(3, repeat // 3)),
    }
    return info, res


def tote_frame(o3d, np, folder, repeat):
    cam, depth, intr = load_scene(o3d, np, folder)
    labels = np.asarray(o3d.io.read_image(os.path.join(folder, "instance_label.png")))
    depth_img = o3d.geometry.Image(depth)
    scale = cam["depth_scale_m"]
    flat_depth = depth.reshape(-1)
    flat_labels = labels.reshape(-1)
    masks = [np.nonzero((flat_labels == k) & (flat_depth > 0))[0] for k in range(1, 9)]

    def frame(box):
        # Organized deprojection keeps one point per pixel, so mask pixel indices select points.
        pcd = deproject(o3d, depth_img, intr, scale, organized=True)
        out = []
        for idx in masks:
            inst = pcd.select_by_index(idx)
            lab = np.asarray(inst.cluster_dbscan(EPS_M, MIN_POINTS))
            if lab.size == 0 or lab.max() < 0:
                out.append(None)
                continue
            big = np.bincount(lab[lab >= 0]).argmax()
            kept = inst.select_by_index(np.nonzero(lab == big)[0])
            if len(kept.points) < 4:
                out.append(None)
                continue
            try:
                out.append(box(kept))
            except RuntimeError:  # degenerate (flat) clusters
                out.append(None)
        return out

    n = max(3, repeat // 3)
    return {"points_per_mask": [int(len(m)) for m in masks]}, {
        "seed1_frame_pca_box": timed(lambda: frame(lambda p: p.get_oriented_bounding_box()), n),
        "seed1_frame_minimal_box": timed(lambda: frame(lambda p: p.get_minimal_oriented_bounding_box()), n),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2, help="OpenMP threads for Open3D (default 2)")
    ap.add_argument("--repeat", type=int, default=15, help="timed runs per stage (DBSCAN: a third)")
    ap.add_argument("--shared", default=os.environ.get("PICKCELL_SHARED", "/work/shared"))
    args = ap.parse_args()
    os.environ["OMP_NUM_THREADS"] = str(args.threads)
    ensure_open3d()
    import numpy as np
    import open3d as o3d

    rgbd = os.path.join(args.shared, "data", "rgbd")
    report = {"open3d": o3d.__version__, "threads": args.threads, "load": os.getloadavg()}
    for name, rel in [("cheezit", "tabletop-realsense/cheezit"), ("floor", "floor-realsense/data")]:
        info, res = scene_stages(o3d, np, os.path.join(rgbd, rel), args.repeat)
        report[name] = {"info": info, "stages": res}
    info, res = tote_frame(o3d, np, os.path.join(rgbd, "tote-instance-masks"), args.repeat)
    report["tote"] = {"info": info, "stages": res}
    report["load_after"] = os.getloadavg()
    for scene in ("cheezit", "floor", "tote"):
        for stage, t in report[scene]["stages"].items():
            print(f"{scene}/{stage}: median {t['median_ms']:.2f} ms, min {t['min_ms']:.2f} ms")
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
