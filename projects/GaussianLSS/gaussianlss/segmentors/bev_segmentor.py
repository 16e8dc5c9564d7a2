"""Camera-only BEV segmentor: images -> backbone -> neck -> view transformer -> U-Net -> heads.

Data flow for B samples of N views::

    inputs['imgs']  (B, N, 3, H, W) float, normalised by the data preprocessor
    img_backbone    (B N, 3, H, W) -> tuple of (B N, C_l, H/s_l, W/s_l)
    img_neck        -> (B N, C, fH, fW) (first element of the neck's tuple) -> (B, N, C, fH, fW)
    view_transform  (B, N, C, fH, fW) + camera matrices -> (B, C_bev, H_bev, W_bev)
    bev_decoder     -> (B, C_dec, H_bev, W_bev)
    bev_head        -> dict of logits (see GaussianLSSBEVSegHead)

The camera matrices come from each sample's metainfo (written by the data pipeline) and are
passed to the view transformer as float64 tensors: ``lidar2image`` = ``lidar2img``
(B, N, 4, 4), ``camera_intrinsics`` = ``cam2img``, ``camera2lidar`` = ``cam2lidar``,
``img_aug_matrix`` (B, N, 4, 4) and ``lidar_aug_matrix`` (B, 4, 4) (BEVFusion names), with
``metas`` the list of metainfo dicts.

``predict`` returns the data samples with ``pred_bev`` (:class:`PixelData`): ``seg`` and
``center`` (G, H, W) sigmoid probabilities of the head's groups (``pred_bev.groups``),
``offset`` (2G, H, W) BEV pixels, ``map`` (L, H, W) probabilities (``pred_bev.map_layers``);
``gt_bev`` stays in the sample for :class:`..evaluation.BEVIoUMetric`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from mmdet3d.models import Base3DDetector
from mmdet3d.registry import MODELS
from torch import Tensor

__all__ = ['GaussianLSSSegmentor', 'stack_camera_matrices']

# metainfo key -> (view-transformer argument, expected shape without the batch)
CAMERA_KEYS = {
    'lidar2img': ('lidar2image', (4, 4)),
    'cam2img': ('camera_intrinsics', (4, 4)),
    'cam2lidar': ('camera2lidar', (4, 4)),
    'img_aug_matrix': ('img_aug_matrix', (4, 4)),
    'lidar_aug_matrix': ('lidar_aug_matrix', (4, 4)),
}


def stack_camera_matrices(metas: Sequence[dict], num_views: int, device: torch.device,
                          dtype: torch.dtype = torch.float32) -> dict[str, Tensor]:
    """Stack the camera/augmentation matrices of B samples into view-transformer tensors.

    Args:
        metas: B metainfo dicts with ``lidar2img``, ``cam2img``, ``cam2lidar``,
            ``img_aug_matrix`` (N, 4, 4) and ``lidar_aug_matrix`` (4, 4) (3x3 intrinsics are
            padded).
        num_views: N, the number of images per sample.
        device: target device.
        dtype: target dtype.

    Returns:
        dict ``lidar2image``, ``camera_intrinsics``, ``camera2lidar``, ``img_aug_matrix``
        (B, N, 4, 4) and ``lidar_aug_matrix`` (B, 4, 4).
    """
    out = {}
    for key, (arg, _) in CAMERA_KEYS.items():
        mats = []
        for i, meta in enumerate(metas):
            if key not in meta:
                raise KeyError(f'GaussianLSSSegmentor: metainfo of sample {i} has no {key!r}; '
                               'the pipeline must load the cameras '
                               '(LoadGaussianLSSMultiViewImages) and pack them')
            m = np.asarray(meta[key], dtype=np.float64)
            if key == 'lidar_aug_matrix':
                if m.shape != (4, 4):
                    raise ValueError(f"metainfo['lidar_aug_matrix'] of sample {i} must be "
                                     f'(4, 4), got {m.shape}')
            else:
                if m.ndim != 3 or m.shape[0] != num_views or m.shape[1:] not in ((3, 3), (4, 4)):
                    raise ValueError(f'metainfo[{key!r}] of sample {i} must be ({num_views}, 4, '
                                     f'4), got {m.shape}')
                if m.shape[1:] == (3, 3):
                    pad = np.tile(np.eye(4), (num_views, 1, 1))
                    pad[:, :3, :3] = m
                    m = pad
            mats.append(m)
        out[arg] = torch.as_tensor(np.stack(mats), dtype=dtype, device=device)
    return out


@MODELS.register_module()
class GaussianLSSSegmentor(Base3DDetector):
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
                 test_cfg: dict | None = None, init_cfg=None) -> None:
        super().__init__(data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.img_backbone = MODELS.build(img_backbone)
        self.img_neck = MODELS.build(img_neck)
        self.view_transform = MODELS.build(view_transform)
        self.bev_decoder = MODELS.build(bev_decoder) if bev_decoder is not None else None
        self.bev_head = MODELS.build(bev_head)
        self.train_cfg = train_cfg
        self.test_cfg = test_cfg

    # -- features ---------------------------------------------------------------------------
    def extract_img_feat(self, imgs: Tensor) -> Tensor:
        """Args:
            imgs: (B, N, 3, H, W) normalised images.

        Returns:
            (B, N, C, fH, fW) image features of the neck.
        """
        if imgs.dim() != 5 or imgs.shape[2] != 3:
            raise ValueError(f"GaussianLSSSegmentor: inputs['imgs'] must be (B, N, 3, H, W), "
                             f'got {tuple(imgs.shape)}')
        b, n = imgs.shape[:2]
        feats = self.img_backbone(imgs.flatten(0, 1))
        feats = self.img_neck(feats)
        if isinstance(feats, (list, tuple)):
            feats = feats[0]
        return feats.reshape(b, n, *feats.shape[1:])

    def extract_feat(self, batch_inputs_dict: dict, batch_data_samples: Sequence) -> Tensor:
        """Decoded BEV features (B, C_dec, H_bev, W_bev) of a batch."""
        if 'imgs' not in batch_inputs_dict:
            raise KeyError("GaussianLSSSegmentor needs inputs['imgs'] (multi-view images)")
        imgs = batch_inputs_dict['imgs']
        img_feats = self.extract_img_feat(imgs)
        metas = [s.metainfo for s in batch_data_samples]
        # float64: the view transformer inverts these matrices (camera geometry in double).
        mats = stack_camera_matrices(metas, imgs.shape[1], imgs.device, torch.float64)
        bev = self.view_transform(img_feats, points=None, metas=metas, **mats)
        if self.bev_decoder is not None:
            bev = self.bev_decoder(bev)
        return bev

    def _forward(self, batch_inputs_dict: dict, batch_data_samples: Sequence | None = None,
                 **kwargs) -> dict[str, Tensor]:
        """Head logits (see ``GaussianLSSBEVSegHead.forward``)."""
        if batch_data_samples is None:
            raise ValueError('GaussianLSSSegmentor needs the data samples (camera matrices) in '
                             'tensor mode too')
        return self.bev_head(self.extract_feat(batch_inputs_dict, batch_data_samples))

    # -- modes ------------------------------------------------------------------------------
    def loss(self, batch_inputs_dict: dict, batch_data_samples: Sequence,
             **kwargs) -> dict[str, Tensor]:
        """Weighted losses of every head, plus the view transformer's statistics (no grad).

        Keys without ``loss`` (e.g. ``vt_retained_fraction``) are logged, not optimised.
        """
        preds = self._forward(batch_inputs_dict, batch_data_samples)
        losses = self.bev_head.loss(preds, batch_data_samples)
        aux = getattr(self.view_transform, 'last_aux', None) or {}
        for key in ('retained_fraction', 'num_gaussians_retained'):
            if key in aux:
                value = torch.as_tensor(aux[key], dtype=torch.float32)
                losses[f'vt_{key}'] = value.mean().detach().to(next(iter(losses.values())).device)
        return losses

    def predict(self, batch_inputs_dict: dict, batch_data_samples: Sequence,
                **kwargs) -> Sequence:
        """Data samples with ``pred_bev`` (probabilities; see the module docstring)."""
        preds = self._forward(batch_inputs_dict, batch_data_samples)
        for sample, pred in zip(batch_data_samples, self.bev_head.predict(preds)):
            sample.pred_bev = pred
        return batch_data_samples
