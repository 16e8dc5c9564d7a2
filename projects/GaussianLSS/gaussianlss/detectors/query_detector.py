"""BEVFormer-style camera detector: the rendered BEV decoded by object queries.

This is :class:`.bev_detector.GaussianLSSBEVDet` (images -> backbone -> neck -> any view
transformer -> optional BEV encoder -> head) with the query head
:class:`..heads.GaussianLSSBEVQueryHead` instead of ``CenterHead``: Q learned queries attend
to the BEV with deformable attention, each layer refines their reference points, and the
boxes come out NMS-free. The temporal self-attention and the spatial cross-attention
encoder of BEVFormer are replaced by the view transformer: the BEV the queries read is the
GaussianLSS (or LSS) rendering, as in the GaussianLSS authors' detection code.

What the subclass adds to the BEVDet detector:

* the head defaults to ``GaussianLSSBEVQueryHead`` and, when the head config leaves them
  out, takes ``in_channels`` from the view transformer's ``out_channels`` (no BEV encoder)
  and the x/y of ``point_cloud_range`` from its ``bev_range`` — so swapping the view
  transformer or its BEV extent is one config line;
* a check that the head's ``point_cloud_range`` x/y is the view transformer's
  ``bev_range``: the reference points are normalised to that range and sample the BEV map
  there (a mismatch would shift every prediction, silently).
"""
from __future__ import annotations

import copy
from typing import Any

import numpy as np
from mmdet3d.registry import MODELS

from .bev_detector import GaussianLSSBEVDet

__all__ = ['GaussianLSSBEVFormerDet']

DEFAULT_QUERY_HEAD = dict(type='GaussianLSSBEVQueryHead', num_classes=10, num_query=900,
                          embed_dims=256, num_layers=6)
# z of the reference points and of the default centre filter (nuScenes boxes, LiDAR frame)
DEFAULT_Z_RANGE = (-5.0, 3.0)


@MODELS.register_module()
class GaussianLSSBEVFormerDet(GaussianLSSBEVDet):
    """Camera 3D detector with a BEVFormer-style query head on the rendered BEV.

    Args:
        img_backbone: image backbone config (``mmdet.ResNet``, ``GaussianLSSTimmBackbone``).
        img_neck: image neck config (``AlignConcatNeck``) or a list of them run in sequence
            (:class:`.CameraBEVBase`).
        view_transform: ``GaussianLSSTransform`` or ``LSSBaselineTransform`` config.
        bbox_head: query head config; None = 900 queries, 6 layers, D = 256. Missing
            ``in_channels`` = ``view_transform.out_channels`` (only without a BEV encoder),
            missing ``point_cloud_range`` = the view transformer's ``bev_range`` with z in
            (-5, 3) m.
        bev_backbone: optional BEV encoder (as ``GaussianLSSBEVDet``); the head reads its
            (first) output map, which must still cover ``bev_range``.
        bev_neck: optional BEV neck.
        seg_decoder: optional segmentation branch decoder (joint training).
        seg_head: optional ``GaussianLSSBEVSegHead``.
        data_preprocessor: ``Det3DDataPreprocessor`` config.
        train_cfg: if given, the head's ``train_cfg`` (``dict(assigner=...)``).
        test_cfg: if given, the head's ``test_cfg`` (``max_num``, ``score_threshold``).
        init_cfg: mmengine init config.
    """

    def __init__(self, img_backbone: dict, img_neck: dict, view_transform: dict,
                 bbox_head: dict | None = None, bev_backbone: dict | None = None,
                 bev_neck: dict | None = None, seg_decoder: dict | None = None,
                 seg_head: dict | None = None, data_preprocessor: dict | None = None,
                 train_cfg: dict | None = None, test_cfg: dict | None = None,
                 init_cfg: Any = None, depth_loss: dict | None = None) -> None:
        head = copy.deepcopy(dict(bbox_head) if bbox_head is not None else DEFAULT_QUERY_HEAD)
        bev_range = view_transform.get('bev_range')
        if 'in_channels' not in head:
            if bev_backbone is not None or 'out_channels' not in view_transform:
                raise KeyError('GaussianLSSBEVFormerDet: bbox_head.in_channels is needed when a '
                               'BEV encoder sits between the view transformer and the head (or '
                               'the view transformer config has no out_channels)')
            head['in_channels'] = view_transform['out_channels']
        if 'point_cloud_range' not in head and bev_range is not None:
            x0, y0, x1, y1 = (float(v) for v in bev_range)
            head['point_cloud_range'] = (x0, y0, DEFAULT_Z_RANGE[0], x1, y1, DEFAULT_Z_RANGE[1])
        super().__init__(img_backbone=img_backbone, img_neck=img_neck,
                         view_transform=view_transform, bbox_head=head,
                         bev_backbone=bev_backbone, bev_neck=bev_neck, seg_decoder=seg_decoder,
                         seg_head=seg_head, data_preprocessor=data_preprocessor,
                         train_cfg=train_cfg, test_cfg=test_cfg, init_cfg=init_cfg,
                         depth_loss=depth_loss)
        built_range = getattr(self.view_transform, 'bev_range', None)
        head_range = getattr(self.bbox_head, 'point_cloud_range', None)
        if built_range is not None and head_range is not None:
            got = (head_range[0], head_range[1], head_range[3], head_range[4])
            if not np.allclose(got, [float(v) for v in built_range], atol=1e-4):
                raise ValueError(f'GaussianLSSBEVFormerDet: bbox_head point_cloud_range x/y '
                                 f'{got} must be the view transformer bev_range '
                                 f'{tuple(built_range)} (the reference points sample the BEV '
                                 'map over that range)')
