"""Writes tests/data/tiny_yolo.onnx: a tiny hand-wired network with the
input and output layout of a YOLOv5 export (input [1, 3, 64, 64] RGB in
[0, 1]; output [1, 16, 6] rows of cx, cy, w, h, objectness, class score, in
input pixels), for testing kitpick's ONNX person detector without any
downloaded model. Each 16 x 16 cell of the input predicts a box covering
itself, with objectness high where the cell is dark (people in the test
images are dark on a light background) and class 0 ("person") at 1.

    python3 make_tiny_yolo.py   (needs the `onnx` and `numpy` packages)
"""
import os
import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

cells = 4
size = 64
step = size // cells
boxes = np.array(
    [[(c + 0.5) * step, (r + 0.5) * step, step, step] for r in range(cells) for c in range(cells)],
    dtype=np.float32,
).reshape(1, cells * cells, 4)

nodes = [
    helper.make_node("AveragePool", ["images"], ["pooled"], kernel_shape=[step, step], strides=[step, step]),
    helper.make_node("ReduceMean", ["pooled"], ["grey"], axes=[1], keepdims=1),
    helper.make_node("Sub", ["half", "grey"], ["dark"]),
    helper.make_node("Mul", ["dark", "gain"], ["logit"]),
    helper.make_node("Sigmoid", ["logit"], ["obj4"]),
    helper.make_node("Reshape", ["obj4", "shape_obj"], ["obj"]),
    helper.make_node("Concat", ["boxes", "obj", "cls"], ["output0"], axis=2),
]
inits = [
    numpy_helper.from_array(np.array(0.5, dtype=np.float32), "half"),
    numpy_helper.from_array(np.array(20.0, dtype=np.float32), "gain"),
    numpy_helper.from_array(np.array([1, cells * cells, 1], dtype=np.int64), "shape_obj"),
    numpy_helper.from_array(boxes, "boxes"),
    numpy_helper.from_array(np.ones((1, cells * cells, 1), dtype=np.float32), "cls"),
]
graph = helper.make_graph(
    nodes,
    "tiny_yolo",
    [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
    [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, cells * cells, 6])],
    inits,
)
model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="kitpick")
model.ir_version = 8
onnx.checker.check_model(model)
out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "data", "tiny_yolo.onnx")
onnx.save(model, out)
print("wrote", os.path.normpath(out), os.path.getsize(out), "bytes")
