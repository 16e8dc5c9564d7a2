"""Deployment of the plugin's models: ONNX export (:mod:`.export`) and evaluation of the
exported files in ONNX Runtime on the CPU (:mod:`.runtime`); docs/deployment.md.

Not imported by the plugin package (it needs ``onnx`` / ``onnxruntime`` only when used):
``from projects.GaussianLSS.gaussianlss_tools.deployment import export_onnx``.
"""
from .export import (INPUT_NAMES, DetectorExport, SegmentorExport, check_splat_mode,
                     export_module, export_onnx, float64_to_float32, has_float64,
                     inputs_from_batch, inputs_from_data, model_kind, read_metadata)

__all__ = ['INPUT_NAMES', 'SegmentorExport', 'DetectorExport', 'export_module', 'export_onnx',
           'inputs_from_batch', 'inputs_from_data', 'model_kind', 'read_metadata',
           'check_splat_mode', 'float64_to_float32', 'has_float64']
