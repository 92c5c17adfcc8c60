"""`tinypose eval`: predictions from a checkpoint, an ONNX engine or a BOP result CSV, scored with the
PoseCNN AUC (ADD-S, ADD(-S)) and BOP19 average recall, with a per-object report.

Submodules import numpy at most at import time; torch, onnxruntime, scipy and the renderer are imported by
the functions that need them.
"""
