#!/usr/bin/env python3
"""Reference YOLOv8-seg pipeline in Python onnxruntime + numpy, with the same preprocessing and
decoding as pickcell's `perception::onnx` (letterbox pad 114 with the OpenCV INTER_LINEAR
sampling formula, RGB 0..1, best class > threshold, class-aware greedy NMS, boxes mapped back
through the exact letterbox map, masks sampled at frame pixel centres).

The Rust tests run it to check that pickcell's scores, boxes and masks match onnxruntime's.

Usage:
    onnx_reference.py MODEL IMAGE.png [IMAGE.png ...] [--conf 0.25] [--iou 0.45]
                      [--max-det 100] [--threads 2] [--mask-threshold 0.5]
Prints JSON: {"results": [{"image": ..., "detections": [{"class_id", "score", "bbox",
"mask_pixels", "mask_centroid"}]}]}. Needs: numpy, onnxruntime (pip install onnxruntime==1.31.1 numpy).
"""

import argparse
import json
import struct
import sys
import zlib

import numpy as np


def load_png_rgb(path):
    """Decodes an 8-bit RGB or RGBA, non-interlaced PNG into an (H, W, 3) uint8 array."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG file")
    pos, idat, header = 8, [], None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    width, height, depth, color, _, _, interlace = header
    if depth != 8 or color not in (2, 6) or interlace != 0:
        raise ValueError(f"{path}: only 8-bit RGB/RGBA non-interlaced PNGs are supported")
    channels = 3 if color == 2 else 4
    raw = zlib.decompress(b"".join(idat))
    stride = width * channels
    out = np.zeros((height, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(height):
        ftype = raw[y * (stride + 1)]
        line = np.frombuffer(raw, dtype=np.uint8, count=stride, offset=y * (stride + 1) + 1).astype(np.int32)
        if ftype == 0:
            cur = line
        elif ftype == 2:
            cur = (line + prev) & 0xFF
        else:
            cur = line.copy()
            for x in range(stride):
                a = cur[x - channels] if x >= channels else 0
                b = prev[x]
                c = prev[x - channels] if x >= channels else 0
                if ftype == 1:
                    pred = a
                elif ftype == 3:
                    pred = (a + b) >> 1
                else:
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                cur[x] = (cur[x] + pred) & 0xFF
        out[y] = cur
        prev = cur
    return out.reshape(height, width, channels)[:, :, :3]


def letterbox_transform(w, h, in_w, in_h):
    r = min(in_w / w, in_h / h)
    rw = min(max(int(round(w * r)), 1), in_w)
    rh = min(max(int(round(h * r)), 1), in_h)
    return {"rw": rw, "rh": rh, "pl": (in_w - rw) // 2, "pt": (in_h - rh) // 2,
            "sx": rw / w, "sy": rh / h, "w": w, "h": h, "in_w": in_w, "in_h": in_h}


def preprocess(rgb, t, pad=114):
    """(H, W, 3) uint8 -> (1, 3, in_h, in_w) float32 letterboxed, 0..1."""
    h, w, _ = rgb.shape
    rw, rh = t["rw"], t["rh"]
    if rw == w and rh == h:
        resized = rgb.astype(np.float32)
    else:
        def taps(n_dst, n_src):
            s = np.maximum((np.arange(n_dst, dtype=np.float64) + 0.5) / (n_dst / n_src) - 0.5, 0.0)
            i0 = np.minimum(np.floor(s).astype(np.int64), n_src - 1)
            i1 = np.minimum(i0 + 1, n_src - 1)
            return i0, i1, np.clip(s - i0, 0.0, 1.0).astype(np.float32)
        x0, x1, wx = taps(rw, w)
        y0, y1, wy = taps(rh, h)
        img = rgb.astype(np.float32)
        top = img[y0][:, x0] + (img[y0][:, x1] - img[y0][:, x0]) * wx[None, :, None]
        bot = img[y1][:, x0] + (img[y1][:, x1] - img[y1][:, x0]) * wx[None, :, None]
        resized = top + (bot - top) * wy[:, None, None]
    out = np.full((t["in_h"], t["in_w"], 3), float(pad), dtype=np.float32)
    out[t["pt"]:t["pt"] + rh, t["pl"]:t["pl"] + rw] = resized
    return (out / 255.0).transpose(2, 0, 1)[None].astype(np.float32)


def iou(a, b):
    iw = max(min(a[2], b[2]) - max(a[0], b[0]), 0.0)
    ih = max(min(a[3], b[3]) - max(a[1], b[1]), 0.0)
    inter = iw * ih
    union = max(a[2] - a[0], 0) * max(a[3] - a[1], 0) + max(b[2] - b[0], 0) * max(b[3] - b[1], 0) - inter
    return inter / union if union > 0 else 0.0


def postprocess(out0, out1, t, conf=0.25, iou_thr=0.45, max_det=100, mask_threshold=0.5, nc=None):
    """YOLOv8-seg decoding; returns detections in frame pixels."""
    rows = out0[0]
    nm = out1.shape[1] if out1 is not None else 0
    nc = rows.shape[0] - 4 - nm if nc is None else nc
    scores = rows[4:4 + nc]
    best = scores.argmax(axis=0)
    best_score = scores[best, np.arange(scores.shape[1])]
    idx = np.nonzero(best_score > conf)[0]
    cx, cy, bw, bh = rows[0, idx], rows[1, idx], rows[2, idx], rows[3, idx]
    boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
    cand_scores = best_score[idx]
    cand_cls = best[idx]
    order = sorted(range(len(idx)), key=lambda i: (-cand_scores[i], i))
    kept = []
    for i in order:
        if len(kept) >= max_det:
            break
        if not any(cand_cls[k] == cand_cls[i] and iou(boxes[k], boxes[i]) > iou_thr for k in kept):
            kept.append(i)
    dets = []
    for i in kept:
        b = boxes[i]
        fb = [float(np.clip((b[0] - t["pl"]) / t["sx"], 0, t["w"])), float(np.clip((b[1] - t["pt"]) / t["sy"], 0, t["h"])),
              float(np.clip((b[2] - t["pl"]) / t["sx"], 0, t["w"])), float(np.clip((b[3] - t["pt"]) / t["sy"], 0, t["h"]))]
        det = {"class_id": int(cand_cls[i]), "score": float(cand_scores[i]), "bbox": fb}
        if out1 is not None:
            det["mask_pixels"], det["mask_centroid"] = mask_pixels(out1[0], rows[4 + nc:, idx[i]], fb, t, mask_threshold)
        dets.append(det)
    return dets


def mask_pixels(protos, coeffs, fb, t, threshold):
    """Count and centroid (x, y) of the pixels whose centre is in the box and whose bilinearly
    sampled logit exceeds the cut."""
    k, ph, pw = protos.shape
    first = lambda v, m: min(max(int(np.ceil(v - 0.5)), 0), m)
    c0, c1 = first(fb[0], t["w"]), max(first(fb[2], t["w"]), first(fb[0], t["w"]))
    r0, r1 = first(fb[1], t["h"]), max(first(fb[3], t["h"]), first(fb[1], t["h"]))
    if c1 <= c0 or r1 <= r0:
        return 0, None
    logits = np.tensordot(coeffs.astype(np.float32), protos, axes=(0, 0))

    def taps(centres, scale, pad, cells_per_input, n):
        s = (centres * scale + pad) * cells_per_input
        p = np.maximum(s - 0.5, 0.0)
        i0 = np.minimum(np.floor(p).astype(np.int64), n - 1)
        i1 = np.minimum(i0 + 1, n - 1)
        return i0, i1, np.clip(p - i0, 0.0, 1.0)
    x0, x1, wx = taps(np.arange(c0, c1) + 0.5, t["sx"], t["pl"], pw / t["in_w"], pw)
    y0, y1, wy = taps(np.arange(r0, r1) + 0.5, t["sy"], t["pt"], ph / t["in_h"], ph)
    top = logits[y0][:, x0] + (logits[y0][:, x1] - logits[y0][:, x0]) * wx[None, :]
    bot = logits[y1][:, x0] + (logits[y1][:, x1] - logits[y1][:, x0]) * wx[None, :]
    val = top + (bot - top) * wy[:, None]
    cut = np.log(threshold / (1 - threshold))
    ys, xs = np.nonzero(val > cut)
    if len(xs) == 0:
        return 0, None
    return int(len(xs)), [float(xs.mean() + c0), float(ys.mean() + r0)]


def make_session(model, threads):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("images", nargs="+")
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--iou", type=float, default=0.45)
    ap.add_argument("--max-det", type=int, default=100)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--mask-threshold", type=float, default=0.5)
    args = ap.parse_args()
    sess = make_session(args.model, args.threads)
    inp = sess.get_inputs()[0]
    in_h, in_w = inp.shape[2], inp.shape[3]
    results = []
    for path in args.images:
        rgb = load_png_rgb(path)
        t = letterbox_transform(rgb.shape[1], rgb.shape[0], in_w, in_h)
        x = preprocess(rgb, t)
        outs = sess.run(None, {inp.name: x})
        out1 = outs[1] if len(outs) > 1 else None
        dets = postprocess(outs[0], out1, t, args.conf, args.iou, args.max_det, args.mask_threshold)
        results.append({"image": path, "detections": dets})
    json.dump({"results": results}, sys.stdout)
    print()


if __name__ == "__main__":
    main()
