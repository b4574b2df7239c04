#!/usr/bin/env python3
"""Times Python onnxruntime on a YOLOv8-seg model and one image, stage by stage, with the same
preprocessing and decoding as pickcell (see onnx_reference.py): the other column of
`cargo bench --bench onnx`, which runs this script in the same run, back to back with ours.

Usage:
    bench_onnx_python.py MODEL IMAGE.png [--iters 20] [--warmup 2] [--threads 2] [--conf 0.25]
Prints one JSON line: {"model", "threads", "iters", "preprocess_ms", "inference_ms",
"postprocess_ms", "total_ms"}: medians over the iterations; "cpu_ms": process CPU time per
frame (all threads); and "detections".
Needs numpy and onnxruntime (pip install onnxruntime==1.31.1 numpy).
"""

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import onnx_reference as ref  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("image")
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--iou", type=float, default=0.45)
    args = ap.parse_args()

    sess = ref.make_session(args.model, args.threads)
    inp = sess.get_inputs()[0]
    in_h, in_w = inp.shape[2], inp.shape[3]
    rgb = ref.load_png_rgb(args.image)
    pre, run, post = [], [], []
    dets = []
    cpu_start = None
    for i in range(args.warmup + args.iters):
        if i == args.warmup:
            cpu_start = time.process_time()
        t0 = time.perf_counter()
        t = ref.letterbox_transform(rgb.shape[1], rgb.shape[0], in_w, in_h)
        x = ref.preprocess(rgb, t)
        t1 = time.perf_counter()
        outs = sess.run(None, {inp.name: x})
        t2 = time.perf_counter()
        dets = ref.postprocess(outs[0], outs[1] if len(outs) > 1 else None, t, args.conf, args.iou)
        t3 = time.perf_counter()
        if i >= args.warmup:
            pre.append(t1 - t0)
            run.append(t2 - t1)
            post.append(t3 - t2)
    cpu_ms = (time.process_time() - cpu_start) * 1000.0 / args.iters
    ms = lambda v: statistics.median(v) * 1000.0
    totals = [a + b + c for a, b, c in zip(pre, run, post)]
    print(json.dumps({
        "model": os.path.basename(args.model),
        "threads": args.threads,
        "iters": args.iters,
        "preprocess_ms": ms(pre),
        "inference_ms": ms(run),
        "postprocess_ms": ms(post),
        "total_ms": ms(totals),
        "cpu_ms": cpu_ms,
        "detections": len(dets),
    }))


if __name__ == "__main__":
    main()
