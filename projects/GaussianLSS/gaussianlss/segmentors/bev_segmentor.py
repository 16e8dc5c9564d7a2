"""Camera-only BEV segmentor: the camera-to-BEV core, a U-Net and segmentation heads.

Data flow for B samples of N views: images -> BEV as :class:`..camera_bev_base.CameraBEVBase`
(backbone, neck, cameras from the metainfo, view transformer), then::

    bev_decoder     (B, C_bev, H_bev, W_bev) -> (B, C_dec, H_bev, W_bev)
    bev_head        -> dict of logits (see GaussianLSSBEVSegHead)

``predict`` returns the data samples with ``pred_bev`` (:class:`PixelData`): ``seg`` and
``center`` (G, H, W) sigmoid probabilities of the head's groups (``pred_bev.groups``),
``offset`` (2G, H, W) BEV pixels, ``map`` (L, H, W) probabilities (``pred_bev.map_layers``);
``gt_bev`` stays in the sample for :class:`..evaluation.BEVIoUMetric`.
"""
from __future__ import annotations

from typing import Sequence

from mmdet3d.registry import MODELS
from torch import Tensor

from ..camera_bev_base import CameraBEVBase
from ..structures import ViewTransformAux

__all__ = ['GaussianLSSSegmentor']


@MODELS.register_module()
class GaussianLSSSegmentor(CameraBEVBase):
    """Multi-view camera BEV segmentation model (GaussianLSS or the LSS baseline).

    Every stage is built from its config with ``MODELS.build``, so changing
    ``view_transform.type`` swaps GaussianLSS for the LSS baseline.

    Args:
        img_backbone: image backbone config (``GaussianLSSTimmBackbone``, ``mmdet.ResNet``).
        img_neck: neck config (``AlignConcatNeck``); returns a tuple, the first map is used.
        view_transform: view transformer config (``GaussianLSSTransform``,
            ``LSSBaselineTransform``).
        bev_decoder: BEV decoder config (``GaussianLSSUNetDecoder``) or None.
        bev_head: head config (``GaussianLSSBEVSegHead``).
        data_preprocessor: ``Det3DDataPreprocessor`` config (mean/std, bgr_to_rgb).
        train_cfg: unused, accepted for mmdet3d config compatibility.
        test_cfg: unused, accepted for mmdet3d config compatibility.
        init_cfg: mmengine init config.
    """

    def __init__(self, img_backbone: dict, img_neck: dict, view_transform: dict,
                 bev_head: dict, bev_decoder: dict | None = None,
                 data_preprocessor: dict | None = None, train_cfg: dict | None = None,
                 test_cfg: dict | None = None, init_cfg=None,
                 depth_loss: dict | None = None) -> None:
        super().__init__(img_backbone, img_neck, view_transform,
                         data_preprocessor=data_preprocessor, init_cfg=init_cfg,
                         depth_loss=depth_loss)
        self.bev_decoder = MODELS.build(bev_decoder) if bev_decoder is not None else None
        self.bev_head = MODELS.build(bev_head)
        self.train_cfg = train_cfg
        self.test_cfg = test_cfg

    def extract_feat(self, batch_inputs_dict: dict,
                     batch_data_samples: Sequence) -> tuple[Tensor, ViewTransformAux]:
        """Decoded BEV features (B, C_dec, H_bev, W_bev) of a batch and the view
        transformer's aux."""
        bev, aux = self.extract_bev_feat(batch_inputs_dict, batch_data_samples)
        if self.bev_decoder is not None:
            bev = self.bev_decoder(bev)
        return bev, aux

    def head_forward(self, batch_inputs_dict: dict, batch_data_samples: Sequence | None
                     ) -> tuple[dict[str, Tensor], ViewTransformAux]:
        """Head logits (see ``GaussianLSSBEVSegHead.forward``) and the view transformer's
        aux."""
        samples = self._check_samples(batch_data_samples)
        feats, aux = self.extract_feat(batch_inputs_dict, samples)
        return self.bev_head(feats), aux

    def _forward(self, batch_inputs_dict: dict, batch_data_samples: Sequence | None = None,
                 **kwargs) -> dict[str, Tensor]:
        """Head logits (see ``GaussianLSSBEVSegHead.forward``)."""
        return self.head_forward(batch_inputs_dict, batch_data_samples)[0]

    # -- modes ------------------------------------------------------------------------------
    def loss(self, batch_inputs_dict: dict, batch_data_samples: Sequence,
             **kwargs) -> dict[str, Tensor]:
        """Weighted losses of every head, plus the view transformer's statistics (no grad).

        Keys without ``loss`` (e.g. ``vt_retained_fraction``) are logged, not optimised.
        """
        preds, aux = self.head_forward(batch_inputs_dict, batch_data_samples)
        losses = self.bev_head.loss(preds, batch_data_samples)
        losses.update(self.depth_losses(aux, batch_data_samples))
        losses.update(self.view_transform_log_values(aux, next(iter(losses.values())).device))
        return losses

    def predict(self, batch_inputs_dict: dict, batch_data_samples: Sequence,
                **kwargs) -> Sequence:
        """Data samples with ``pred_bev`` (probabilities; see the module docstring)."""
        return self.predict_with_aux(batch_inputs_dict, batch_data_samples)[0]

    def predict_with_aux(self, batch_inputs_dict: dict, batch_data_samples: Sequence
                         ) -> tuple[Sequence, ViewTransformAux]:
        """:meth:`predict`'s data samples and the view transformer's aux of the forward."""
        preds, aux = self.head_forward(batch_inputs_dict, batch_data_samples)
        for sample, pred in zip(batch_data_samples, self.bev_head.predict(preds)):
            sample.pred_bev = pred
        return batch_data_samples, aux
