#!/usr/bin/env python3
"""Builds the small ONNX models pickcell's decoder tests run through ONNX Runtime.

Each model takes an image input and returns constant tensors whose decoding is known exactly
(the input is used, multiplied by zero, so it stays a real input of the graph). The tensors are
written out here in full; tests/onnx_synthetic.rs states the detections they must decode to.

    python3 scripts/make_test_models.py OUTDIR

writes into OUTDIR:
  yolo_det.onnx      detection-only YOLOv8: output0 [1, 4+3, 4], input [1,3,64,64]
  yolo_seg.onnx      YOLOv8-seg: output0 [1, 4+3+2, 4], output1 [1, 2, 16, 16]; dynamic input
                     [1,3,h,w] with ultralytics metadata names / imgsz [64, 64] / stride / task
  yolact.onnx        YOLACT: loc [1,4,4], conf [1,4,3], mask [1,4,2], priors [4,4],
                     proto [1,16,16,2] (HWC), input [1,3,64,64]
  yolact_nopriors.onnx  the same without priors (4 priors generated from the config)
  unknown.onnx       outputs logits [1, 1000] and feat [1, 3]: no known layout
  two_inputs.onnx    two inputs: not an image model
Needs the `onnx` and `numpy` packages (pip install onnx numpy).
"""

import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
IR_VERSION = 8


def anchors_tensor(anchors):
    """[1, rows, N] channel-major from per-anchor columns."""
    cols = np.array(anchors, dtype=np.float32).T
    return cols[None]


# Four anchors, 3 classes, input 64x64 (see tests/onnx_synthetic.rs for what they decode to).
#            cx    cy    w     h     class scores        mask coefficients
YOLO_ANCHORS = [
    [32.0, 32.0, 16.0, 8.0, 0.1, 0.9, 0.2, 1.0, 0.0],  # class 1, 0.9
    [33.0, 32.0, 16.0, 8.0, 0.0, 0.8, 0.0, 1.0, 0.0],  # suppressed by anchor 0 (same class)
    [10.0, 20.0, 4.0, 4.0, 0.6, 0.0, 0.0, 0.0, 1.0],  # class 0, 0.6
    [50.0, 50.0, 8.0, 8.0, 0.1, 0.1, 0.1, 0.0, 1.0],  # below any threshold
]


def protos_chw():
    """Channel 0: +1 on prototype columns 0..7, -1 on 8..15. Channel 1: constant 5."""
    p = np.zeros((2, 16, 16), dtype=np.float32)
    p[0, :, :8] = 1.0
    p[0, :, 8:] = -1.0
    p[1] = 5.0
    return p


def graph_with_constants(name, input_shape, outputs, metadata=None, extra_inputs=()):
    """A graph whose outputs are constants plus 0 * mean(input)."""
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        helper.make_node("Constant", [], ["zero"], value=numpy_helper.from_array(np.array(0.0, dtype=np.float32))),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
    ]
    graph_outputs = []
    for out_name, array in outputs:
        const = f"{out_name}_const"
        nodes.append(helper.make_node("Constant", [], [const], value=numpy_helper.from_array(array.astype(np.float32))))
        nodes.append(helper.make_node("Add", [const, "nothing"], [out_name]))
        graph_outputs.append(helper.make_tensor_value_info(out_name, TensorProto.FLOAT, list(array.shape)))
    inputs = [helper.make_tensor_value_info("images", TensorProto.FLOAT, input_shape)]
    for extra in extra_inputs:
        inputs.append(helper.make_tensor_value_info(extra, TensorProto.FLOAT, [1]))
    graph = helper.make_graph(nodes, name, inputs, graph_outputs)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="pickcell-tests")
    model.ir_version = IR_VERSION
    for key, value in (metadata or {}).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    return model


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: make_test_models.py OUTDIR")
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)

    det = anchors_tensor([a[:7] for a in YOLO_ANCHORS])
    onnx.save(graph_with_constants("yolo_det", [1, 3, 64, 64], [("output0", det)]), os.path.join(out, "yolo_det.onnx"))

    seg = anchors_tensor(YOLO_ANCHORS)
    meta = {
        "names": "{0: 'can', 1: 'bottle', 2: \"it's\"}",
        "imgsz": "[64, 64]",
        "stride": "32",
        "task": "segment",
    }
    onnx.save(
        graph_with_constants("yolo_seg", [1, 3, "h", "w"], [("output0", seg), ("output1", protos_chw()[None])], meta),
        os.path.join(out, "yolo_seg.onnx"),
    )

    # YOLACT: priors (cx, cy, w, h) relative, loc offsets, softmax conf with background column 0.
    priors = np.array([
        [0.5, 0.5, 0.25, 0.125],
        [0.5, 0.5, 0.25, 0.125],
        [0.15625, 0.3125, 0.0625, 0.0625],
        [0.5, 0.5, 1.0, 1.0],
    ], dtype=np.float32)
    loc = np.array([[0, 0, 0, 0], [0.1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], dtype=np.float32)
    conf = np.array([
        [0.05, 0.05, 0.9],
        [0.1, 0.1, 0.8],
        [0.3, 0.7, 0.0],
        [0.95, 0.025, 0.025],
    ], dtype=np.float32)
    coeffs = np.array([[1, 0], [1, 0], [0, 1], [0, 1]], dtype=np.float32)
    proto_hwc = protos_chw().transpose(1, 2, 0)
    onnx.save(
        graph_with_constants("yolact", [1, 3, 64, 64], [
            ("loc", loc[None]), ("conf", conf[None]), ("mask", coeffs[None]), ("priors", priors), ("proto", proto_hwc[None]),
        ]),
        os.path.join(out, "yolact.onnx"),
    )

    # YOLACT without priors: pickcell generates them (yolact_priors: one 2x2 level, scale 32 of
    # max size 64, aspect 1): centres (0.25|0.75, 0.25|0.75), width = height = 0.5.
    loc4 = np.zeros((4, 4), dtype=np.float32)
    conf4 = np.array([[0.1, 0.0, 0.9], [0.9, 0.05, 0.05], [0.9, 0.05, 0.05], [0.4, 0.6, 0.0]], dtype=np.float32)
    coeffs4 = np.array([[1, 0], [0, 1], [0, 1], [0, 1]], dtype=np.float32)
    onnx.save(
        graph_with_constants("yolact_nopriors", [1, 3, 64, 64], [
            ("loc", loc4[None]), ("conf", conf4[None]), ("mask", coeffs4[None]), ("proto", proto_hwc[None]),
        ]),
        os.path.join(out, "yolact_nopriors.onnx"),
    )

    onnx.save(
        graph_with_constants("unknown", [1, 3, 64, 64], [("logits", np.zeros((1, 1000))), ("feat", np.zeros((1, 3)))]),
        os.path.join(out, "unknown.onnx"),
    )
    onnx.save(
        graph_with_constants("two_inputs", [1, 3, 64, 64], [("output0", det)], extra_inputs=["scale"]),
        os.path.join(out, "two_inputs.onnx"),
    )
    print(out)


if __name__ == "__main__":
    main()
