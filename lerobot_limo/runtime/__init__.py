"""Running a trained LiMo policy outside training: ONNX export (export.py), the torch and ONNX Runtime
backends (backends.py), image/goal/camera inputs (sources.py), pictures of the paths (pictures.py) and
limo-infer's library side (infer.py)."""
