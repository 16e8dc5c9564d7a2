"""The camera-to-BEV core every model of the plugin shares.

Data flow for B samples of N views::

    inputs['imgs']  (B, N, 3, H, W) float, normalised by the data preprocessor
    img_backbone    (B N, 3, H, W) -> tuple of (B N, C_l, H/s_l, W/s_l)
    img_neck        -> (B N, C, fH, fW) (the first map of its output) -> (B, N, C, fH, fW)
                    (one neck, or a list of necks run in sequence: e.g. mmdet FPN, then
                    AlignConcatNeck)
    cameras         the data samples' metainfo -> :class:`.structures.CameraInputs`
    view_transform  (B, N, C, fH, fW) + cameras -> :class:`.structures.ViewTransformResult`:
                    ``bev`` (B, C_bev, H_bev, W_bev) and ``aux``
                    (:class:`.structures.ViewTransformAux`)
    depth_loss      optional: ``aux.depth_logits`` against the samples' LiDAR ``gt_depth``
                    (B, N, fH, fW) (``GaussianLSSLidarDepth``)

:class:`CameraBEVBase` owns these stages: :meth:`CameraBEVBase.extract_bev_feat` returns the
view transformer's result, and the models hand its ``aux`` on explicitly, to
:meth:`CameraBEVBase.depth_losses` and :meth:`CameraBEVBase.view_transform_log_values` in
``loss`` (the logged ``vt_*`` values) and out of ``predict_with_aux`` (for the tools); the
model keeps nothing of a forward. The segmentor and the detectors differ only in what they
put on the BEV (a U-Net and segmentation heads; a BEV encoder and a 3D box head).
The BEV is in the augmented LiDAR frame (:mod:`.geometry`); ``view_transform.type``
is ``GaussianLSSTransform`` or ``LSSBaselineTransform`` (any transformer with the call
``view_transform(img_feats, cameras) -> ViewTransformResult``,
:class:`.view_transforms.common.ViewTransformBase`).
"""
from __future__ import annotations

from typing import Any, Sequence

import torch
from mmdet3d.models import Base3DDetector
from mmdet3d.registry import MODELS
from torch import Tensor, nn

from .structures import CameraInputs, ViewTransformAux, ViewTransformResult

__all__ = ['CameraBEVBase']


class CameraBEVBase(Base3DDetector):
    """Images -> image features -> camera inputs -> view transform -> BEV.

    Args:
        img_backbone: image backbone config (``GaussianLSSTimmBackbone``, ``mmdet.ResNet``).
        img_neck: image neck config (``AlignConcatNeck``), or a list of neck configs run in
            sequence (an ``nn.Sequential``: each neck takes the previous one's whole output,
            the first the backbone's tuple of maps), e.g. ``[mmdet FPN, AlignConcatNeck]``
            as the authors' detector. The first map of the (last) neck's output is used.
        view_transform: view transformer config.
        depth_loss: optional depth-supervision loss config (``GaussianLSSDepthLoss``): the
            models then add ``loss_depth`` (:meth:`depth_losses`) and every training sample
            needs ``gt_depth`` (the ``GaussianLSSLidarDepth`` pipeline stage).
        data_preprocessor: ``Det3DDataPreprocessor`` config (mean/std, bgr_to_rgb).
        init_cfg: mmengine init config.
    """

    def __init__(self, img_backbone: dict, img_neck: dict | Sequence[dict],
                 view_transform: dict, data_preprocessor: dict | None = None,
                 init_cfg: Any = None, depth_loss: dict | None = None) -> None:
        super().__init__(data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.img_backbone = MODELS.build(img_backbone)
        self.img_neck = self.build_img_neck(img_neck)
        self.view_transform = MODELS.build(view_transform)
        self.depth_loss = MODELS.build(depth_loss) if depth_loss is not None else None

    @staticmethod
    def build_img_neck(img_neck: dict | Sequence[dict]) -> nn.Module:
        """One neck config -> that neck; a list or tuple of configs -> an ``nn.Sequential`` of
        the necks in order (state-dict keys ``img_neck.0.*``, ``img_neck.1.*``, ...)."""
        if isinstance(img_neck, (list, tuple)):
            if not img_neck:
                raise ValueError('CameraBEVBase: img_neck is an empty list; give at least one '
                                 'neck config')
            return nn.Sequential(*[MODELS.build(cfg) for cfg in img_neck])
        return MODELS.build(img_neck)

    def extract_img_feat(self, imgs: Tensor) -> Tensor:
        """Image features of every view.

        Args:
            imgs (Tensor[B, N, 3, H, W]): normalised images.

        Returns:
            Tensor[B, N, C, fH, fW]: the first map of the image neck.
        """
        if imgs.dim() != 5 or imgs.shape[2] != 3:
            raise ValueError(f"{type(self).__name__}: inputs['imgs'] must be (B, N, 3, H, W), "
                             f'got {tuple(imgs.shape)}')
        b, n = imgs.shape[:2]
        feats = self.img_neck(self.img_backbone(imgs.flatten(0, 1)))
        if isinstance(feats, (list, tuple)):
            feats = feats[0]
        return feats.reshape(b, n, *feats.shape[1:])

    def extract_bev_feat(self, batch_inputs_dict: dict,
                         batch_data_samples: Sequence) -> ViewTransformResult:
        """The view transformer's result for a batch: the BEV map and the aux.

        Args:
            batch_inputs_dict: ``imgs`` (Tensor[B, N, 3, H, W]) and optionally ``cameras``
                (a :class:`.structures.CameraInputs`, used instead of the samples' metainfo:
                what the ONNX export passes, tensors in and out).
            batch_data_samples: B data samples whose metainfo holds the camera matrices.

        Returns:
            :class:`.structures.ViewTransformResult`: ``bev`` (Tensor[B, C_bev, H_bev,
            W_bev], augmented LiDAR frame) and ``aux`` (:class:`.structures.ViewTransformAux`,
            its ``depth_logits`` with their graph, for :meth:`depth_losses`).
        """
        if 'imgs' not in batch_inputs_dict:
            raise KeyError(f"{type(self).__name__} needs inputs['imgs'] (multi-view images); "
                           "pack them with PackGaussianLSSInputs(keys=['img', ...])")
        imgs = batch_inputs_dict['imgs']
        img_feats = self.extract_img_feat(imgs)
        cameras = batch_inputs_dict.get('cameras')
        if cameras is None:
            cameras = CameraInputs.from_metainfo(batch_data_samples, imgs.shape[1], imgs.device)
        return self.view_transform(img_feats, cameras)

    def view_transform_log_values(self, aux: ViewTransformAux | None,
                                  device) -> dict[str, Tensor]:
        """The view transformer's statistics of a forward (its ``aux``), to log with the
        losses (:meth:`.structures.ViewTransformAux.log_values`; empty for None)."""
        return aux.log_values(device) if aux is not None else {}

    def depth_losses(self, aux: ViewTransformAux | None,
                     batch_data_samples: Sequence) -> dict[str, Tensor]:
        """``loss_depth`` of a forward's ``aux`` (empty without ``depth_loss``).

        Args:
            aux: the view transformer's aux of the forward (its ``depth_logits`` with
                their graph).
            batch_data_samples: the B data samples with ``gt_depth``.

        Raises:
            KeyError: a sample has no ``gt_depth``, or the aux has no ``depth_logits``.
        """
        if self.depth_loss is None:
            return {}
        logits = getattr(aux, 'depth_logits', None)
        if logits is None:
            raise KeyError(f'{type(self).__name__}: depth_loss needs the view transformer to '
                           f'return aux.depth_logits; {type(self.view_transform).__name__} '
                           'does not')
        targets = []
        for i, sample in enumerate(batch_data_samples):
            if 'gt_depth' not in sample:
                raise KeyError(f'{type(self).__name__}: depth_loss is set but data sample {i} '
                               'has no gt_depth; add LoadPointsFromFile and '
                               'GaussianLSSLidarDepth to the training pipeline')
            targets.append(sample.gt_depth)
        target = torch.stack(targets).to(logits.device)
        vt = self.view_transform
        return dict(loss_depth=self.depth_loss(logits, target, vt.depth_bins, vt.depth_range))

    def predict_with_aux(self, batch_inputs_dict: dict, batch_data_samples: Sequence
                         ) -> tuple[Sequence, ViewTransformAux]:
        """``predict``'s data samples and the view transformer's aux of that forward (what
        the tools read: depth distributions, opacities, retained Gaussians). Implemented by
        the models; ``predict`` is this without the aux."""
        raise NotImplementedError(f'{type(self).__name__} does not implement predict_with_aux')

    def _check_samples(self, batch_data_samples: Sequence | None) -> Sequence:
        if batch_data_samples is None:
            raise ValueError(f'{type(self).__name__} needs the data samples (camera matrices) '
                             f'in tensor mode too')
        return batch_data_samples
