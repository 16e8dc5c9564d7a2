"""Exported models in ONNX Runtime on the CPU: sessions, predictions, evaluation.

:func:`create_session` (``gaussianlss_ops.onnx.create_session``, here for the deployment's
callers) registers the splatting op's custom-op library
(``gaussianlss_ops.onnx.custom_ops_library``) when the graph has ``gaussian_lss`` nodes (a
``--splat standard`` export needs none). :class:`OnnxPredictor` turns a dataloader batch into
the data samples ``model.predict`` returns: the batch goes through the config's data
preprocessor, the ONNX session computes the head maps, and the model's own heads decode them
(``bev_head.predict`` for the segmentor, CenterHead's ``predict_by_feat`` and the detector's
:meth:`..detectors.GaussianLSSBEVDet.pack_predictions` for the detector), so the config's
``test_evaluator`` scores them exactly as ``tools/test.py`` scores the PyTorch model
(:func:`evaluate`). The model used there is built from the config; its weights play no part
(the heads' decoding has none), so no checkpoint is needed.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from gaussianlss_ops.onnx import create_session, uses_custom_ops
from .export import INPUT_NAMES, DetectorExport, SegmentorExport, inputs_from_batch, \
    model_kind, read_metadata

__all__ = ['uses_custom_ops', 'create_session', 'run_session', 'compare_with_eager',
           'OnnxPredictor', 'evaluate']


def run_session(session, inputs: Sequence[Tensor]) -> list[np.ndarray]:
    """Run ``session`` on ``(imgs, lidar2img, img_aug_matrix, lidar_aug_matrix)``."""
    # a float32 export (export_onnx(..., float32=True)) takes the matrices as float32
    types = {i.name: i.type for i in session.get_inputs()}
    feed = {}
    for name, t in zip(INPUT_NAMES, inputs):
        a = t.detach().cpu().contiguous().numpy()
        if types.get(name) == 'tensor(float)' and a.dtype == np.float64:
            a = a.astype(np.float32)
        feed[name] = a
    return session.run(None, feed)


@torch.no_grad()
def compare_with_eager(model: nn.Module, onnx_path: str | Path, inputs: Sequence[Tensor],
                       threads: int | None = None) -> dict[str, float]:
    """Max abs difference of every output between ONNX Runtime and PyTorch eager on
    ``inputs`` (the export wrapper of ``model`` runs the eager side)."""
    from .export import export_module

    wrapper = export_module(model)
    eager = wrapper(*inputs)
    onnx_out = run_session(create_session(onnx_path, threads), inputs)
    if len(onnx_out) != len(eager):
        raise ValueError(f'{onnx_path} has {len(onnx_out)} outputs, the model {len(eager)}')
    return {name: float(np.abs(e.cpu().numpy() - o).max()) if e.numel() else 0.0
            for name, e, o in zip(wrapper.output_names, eager, onnx_out)}


class OnnxPredictor:
    """``model.predict`` with the network run by ONNX Runtime.

    Args:
        model: the config's model (built; its weights are not used).
        onnx_path: the exported file (its metadata must match the model's kind).
        threads: see :func:`create_session`.
    """

    def __init__(self, model: nn.Module, onnx_path: str | Path,
                 threads: int | None = None) -> None:
        self.model = model.eval()
        self.kind = model_kind(model)
        self.meta = read_metadata(onnx_path)
        if self.meta.get('kind') != self.kind:
            raise ValueError(f'{onnx_path} holds a {self.meta.get("kind")} export, the config '
                             f'builds a {self.kind}')
        self.session = create_session(onnx_path, threads)
        self.output_names = [o.name for o in self.session.get_outputs()]

    def head_outputs(self, inputs: Sequence[Tensor]) -> list[Tensor]:
        return [torch.from_numpy(a) for a in run_session(self.session, inputs)]

    @torch.no_grad()
    def predict(self, data_batch: dict) -> list:
        """The data samples of one dataloader batch with the model's predictions."""
        inputs, samples = inputs_from_batch(self.model, data_batch)
        outputs = self.head_outputs(inputs)
        if self.kind == 'segmentor':
            preds = SegmentorExport.unflatten(self.output_names, outputs)
            for sample, pred in zip(samples, self.model.bev_head.predict(preds)):
                sample.pred_bev = pred
            return samples
        preds_dicts, seg = DetectorExport.unflatten(self.output_names, outputs)
        metas = [s.metainfo for s in samples]
        results = self.model.bbox_head.predict_by_feat(preds_dicts, metas)
        return self.model.pack_predictions(samples, results, seg or None)


def evaluate(model: nn.Module, loader, evaluator_cfg: Any, onnx_path: str | Path,
             threads: int | None = None, results_dir: str | None = None) -> dict[str, float]:
    """``evaluator_cfg`` (the config's ``test_evaluator``) over ``loader``, the network in
    ONNX Runtime: what mmengine's test loop does (``process`` per batch, ``evaluate`` over
    the dataset) with :class:`OnnxPredictor` in place of ``model.test_step``.

    ``results_dir``: where a ``NuScenesMetric`` without ``jsonfile_prefix`` writes its
    submission (what ``GaussianLSSResultsDirHook`` does for ``tools/test.py``).

    Returns:
        The metrics, with the names ``tools/test.py`` reports.
    """
    from mmengine.evaluator import Evaluator

    predictor = OnnxPredictor(model, onnx_path, threads)
    evaluator = Evaluator(evaluator_cfg)
    for metric in evaluator.metrics:
        if results_dir is not None and getattr(metric, 'jsonfile_prefix', 0) is None:
            metric.jsonfile_prefix = results_dir
    if hasattr(loader.dataset, 'metainfo'):
        evaluator.dataset_meta = loader.dataset.metainfo
    for batch in loader:
        evaluator.process(data_samples=predictor.predict(batch), data_batch=batch)
    return {k: float(v) for k, v in evaluator.evaluate(len(loader.dataset)).items()}
