"""Deployment tools: ONNX export (``export_onnx.py``), evaluation in ONNX Runtime
(``test_onnx.py``) and the fetch of ONNX Runtime's C API header
(``fetch_onnxruntime_headers.py``). The reusable code lives in
``projects.GaussianLSS.gaussianlss_tools.deployment`` and ``gaussianlss_ops.onnx``
(docs/deployment.md)."""
