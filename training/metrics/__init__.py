"""The field's 6D-pose metrics: BOP pose errors, symmetry sets, the VOCap AUC and BOP19 average recall.

Every function here reproduces the official implementation (bop_toolkit, YCB_Video_toolbox) on the project's
reference vectors (`tests/test_metrics.py`). Units follow BOP: millimetres, pixels and degrees, except the
AUC, whose distances are metres.
"""
