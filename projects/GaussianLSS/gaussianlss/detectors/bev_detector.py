"""Camera-only BEVDet-style 3D detector: the camera-to-BEV core, a BEV encoder and a 3D head.

Data flow for B samples of N views: images -> bev (B, C_bev, H_bev, W_bev) as
:class:`..camera_bev_base.CameraBEVBase` (backbone, neck, cameras from the metainfo, view
transformer: ``GaussianLSSTransform`` or ``LSSBaselineTransform``), then::

    bev_backbone    bev -> tuple of multi-scale BEV maps (optional, e.g. mmdet3d ``SECOND``)
    bev_neck        -> list of BEV maps (optional, e.g. mmdet3d ``SECONDFPN``)
    bbox_head       list of BEV maps -> losses / 3D boxes (mmdet3d ``CenterHead`` interface)
    seg_decoder + seg_head   bev -> BEV segmentation (optional, for joint map/object training)

Without ``bev_backbone``/``bev_neck`` the head gets ``[bev]``.

BEV frame: the augmented LiDAR frame, BEV column along x, row along y (see
docs/architecture.md). This is the layout of mmdet3d's ``CenterHead`` targets (heatmap
``[y_idx, x_idx]`` with ``x_idx = floor((x - pc_range[0]) / (voxel_size[0] out_size_factor))``),
so the head's ``point_cloud_range``/``voxel_size``/``grid_size``/``out_size_factor`` must
describe the same grid as the view transformer's ``bev_range``; the constructor checks this.

``predict`` returns the data samples with ``pred_instances_3d`` (``bboxes_3d``: 9-dim
``LiDARInstance3DBoxes`` ``(x, y, z, dx, dy, dz, yaw, vx, vy)``, bottom-centre origin, in the
*un-augmented* LiDAR frame of the sample: the inverse of ``lidar_aug_matrix`` is applied;
``scores_3d``, ``labels_3d``), an empty ``pred_instances`` (what mmdet3d's ``NuScenesMetric``
reads), and with a segmentation head ``pred_bev`` as the segmentor's.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from mmdet3d.registry import MODELS
from mmdet3d.structures import LiDARInstance3DBoxes
from mmengine.structures import InstanceData
from torch import Tensor, nn

from ..camera_bev_base import CameraBEVBase
from ..geometry import transform_boxes_bev
from ..structures import ViewTransformAux

__all__ = ['GaussianLSSBEVDet', 'check_head_grid', 'boxes_to_original_frame']


def _as_floats(value: Any, name: str) -> list[float]:
    if isinstance(value, Tensor):
        value = value.tolist()
    try:
        return [float(v) for v in value]
    except TypeError as err:
        raise ValueError(f'{name} must be a sequence of numbers, got {value!r}') from err


def check_head_grid(head: Any, bev_range: Sequence[float],
                    bev_shape: Sequence[int] | None = None) -> None:
    """Check that a CenterHead-style head describes the view transformer's BEV grid.

    For every config of the head that has them (``train_cfg``, ``test_cfg``, ``bbox_coder``):

    * ``point_cloud_range``/``pc_range`` x/y equal ``bev_range``;
    * ``grid_size[:2] * voxel_size[:2]`` spans ``bev_range``;
    * with ``bev_shape`` (the head reads the view transformer's grid directly):
      ``voxel_size[:2] * out_size_factor`` is its cell and ``grid_size // out_size_factor`` its
      ``(W, H)``.

    Heads without these settings (e.g. a query head) are not checked.

    Args:
        head: the built head.
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres of the view transformer.
        bev_shape: ``(H, W)`` of the grid the head reads, or None when a BEV encoder sits in
            between (its stride is checked at run time).

    Raises:
        ValueError: naming the head setting that disagrees and both values.
    """
    x0, y0, x1, y1 = (float(v) for v in bev_range)
    cfgs = []
    for name in ('train_cfg', 'test_cfg'):
        cfg = getattr(head, name, None)
        if cfg:
            cfgs.append((name, cfg.get('point_cloud_range', cfg.get('pc_range')),
                         cfg.get('voxel_size'), cfg.get('out_size_factor'),
                         cfg.get('grid_size')))
    coder = getattr(head, 'bbox_coder', None)
    if coder is not None and hasattr(coder, 'pc_range'):
        cfgs.append(('bbox_coder', coder.pc_range, getattr(coder, 'voxel_size', None),
                     getattr(coder, 'out_size_factor', None), None))
    for name, pc_range, voxel, factor, grid in cfgs:
        if pc_range is not None:
            pc = _as_floats(pc_range, f'{name}.point_cloud_range')
            # 6 values (x0, y0, z0, x1, y1, z1) in train_cfg, 2 (x0, y0) in test_cfg/coder
            got = (pc[0], pc[1], pc[3], pc[4]) if len(pc) == 6 else (pc[0], pc[1])
            want = (x0, y0, x1, y1) if len(pc) == 6 else (x0, y0)
            if not np.allclose(got, want, atol=1e-4):
                raise ValueError(f'bbox_head {name} point_cloud_range/pc_range x/y {got} does '
                                 f'not match the view transformer bev_range {want}')
        v = None if voxel is None else _as_floats(voxel, f'{name}.voxel_size')
        g = None if grid is None else [float(x) for x in _as_floats(grid, f'{name}.grid_size')]
        if v is not None and g is not None:
            span = (g[0] * v[0], g[1] * v[1])
            if not np.allclose(span, (x1 - x0, y1 - y0), rtol=1e-4):
                raise ValueError(f'bbox_head {name} grid_size {g[:2]} x voxel_size {v[:2]} '
                                 f'spans {span} m, the view transformer bev_range '
                                 f'{tuple(bev_range)} spans {(x1 - x0, y1 - y0)} m')
        if bev_shape is None or v is None or factor is None:
            continue
        cell = (v[0] * float(factor), v[1] * float(factor))
        want_cell = ((x1 - x0) / bev_shape[1], (y1 - y0) / bev_shape[0])
        if not np.allclose(cell, want_cell, rtol=1e-4):
            raise ValueError(f'bbox_head {name} voxel_size * out_size_factor = {cell} m per '
                             f'head pixel, but the view transformer grid {tuple(bev_shape)} '
                             f'over {tuple(bev_range)} has {want_cell}')
        if g is not None:
            fmap = (int(round(g[1])) // int(factor), int(round(g[0])) // int(factor))
            if fmap != tuple(int(s) for s in bev_shape):
                raise ValueError(f'bbox_head {name} grid_size {g[:2]} // out_size_factor '
                                 f'{factor} gives a {fmap} (H, W) feature map, the view '
                                 f'transformer gives {tuple(bev_shape)}')


def boxes_to_original_frame(boxes: LiDARInstance3DBoxes,
                            lidar_aug_matrix: np.ndarray | None) -> LiDARInstance3DBoxes:
    """Map boxes of the augmented LiDAR frame back to the sample's original LiDAR frame.

    ``X_orig = inv(M) X_aug`` with ``M = lidar_aug_matrix`` (a BEV similarity): centres map
    through ``inv(M)``, sizes divide by its scale, headings and velocities map through its
    2x2 linear part (:func:`..geometry.transform_boxes_bev`).

    Args:
        boxes: (K, 7 or 9) boxes, metres / radians / metres per second.
        lidar_aug_matrix: (4, 4) ``M``, or None for the identity.

    Returns:
        Boxes of the same type, box_dim and device.
    """
    if lidar_aug_matrix is None:
        return boxes
    m = np.asarray(lidar_aug_matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f'lidar_aug_matrix must be (4, 4), got {m.shape}')
    if np.allclose(m, np.eye(4), atol=1e-12) or len(boxes) == 0:
        return boxes
    tensor = boxes.tensor.detach().cpu().numpy().astype(np.float64)
    out = transform_boxes_bev(tensor, np.linalg.inv(m))
    return boxes.new_box(torch.as_tensor(out, dtype=boxes.tensor.dtype))


@MODELS.register_module()
class GaussianLSSBEVDet(CameraBEVBase):
    """Multi-view camera 3D detector with a swappable view transformer (BEVDet-style).

    Every stage is built with ``MODELS.build``; ``view_transform.type`` picks GaussianLSS or
    the LSS baseline, ``bbox_head`` is any head with mmdet3d 1.4 ``CenterHead``'s interface
    (``head.loss(feats, batch_data_samples) -> dict``, ``head.predict(feats,
    batch_data_samples) -> list[InstanceData(bboxes_3d, scores_3d, labels_3d)]``, ``head(feats)``
    for tensor mode), with ``feats`` a list of (B, C, H, W) BEV maps. Subclasses may override
    :meth:`encode_bev` or :meth:`extract_feat` to feed a different head.

    Args:
        img_backbone: image backbone config (``mmdet.ResNet``, ``GaussianLSSTimmBackbone``).
        img_neck: image neck config (``AlignConcatNeck``) or a list of them run in sequence
            (:class:`.CameraBEVBase`); the first map of its output is used.
        view_transform: ``GaussianLSSTransform`` or ``LSSBaselineTransform`` config.
        bbox_head: 3D detection head config (mmdet3d ``CenterHead``).
        bev_backbone: BEV encoder config (e.g. mmdet3d ``SECOND``) or None.
        bev_neck: BEV neck config (e.g. mmdet3d ``SECONDFPN``) or None; needs ``bev_backbone``.
        seg_decoder: BEV decoder of the optional segmentation branch
            (``GaussianLSSUNetDecoder``) or None (``seg_head`` then reads the view
            transformer's BEV directly).
        seg_head: optional ``GaussianLSSBEVSegHead`` config for joint detection + BEV/map
            segmentation; it reads the view transformer's BEV (through ``seg_decoder``).
        data_preprocessor: ``Det3DDataPreprocessor`` config.
        train_cfg: if given, set as ``bbox_head.train_cfg`` (mmdet3d CenterPoint's convention);
            otherwise the head config's own is used.
        test_cfg: likewise for ``bbox_head.test_cfg``.
        init_cfg: mmengine init config.
    """

    def __init__(self, img_backbone: dict, img_neck: dict, view_transform: dict,
                 bbox_head: dict, bev_backbone: dict | None = None,
                 bev_neck: dict | None = None, seg_decoder: dict | None = None,
                 seg_head: dict | None = None, data_preprocessor: dict | None = None,
                 train_cfg: dict | None = None, test_cfg: dict | None = None,
                 init_cfg: Any = None, depth_loss: dict | None = None) -> None:
        if bev_neck is not None and bev_backbone is None:
            raise ValueError('GaussianLSSBEVDet: bev_neck needs a bev_backbone (the neck reads '
                             'the multi-scale maps of the backbone)')
        if seg_decoder is not None and seg_head is None:
            raise ValueError('GaussianLSSBEVDet: seg_decoder given without seg_head')
        super().__init__(img_backbone, img_neck, view_transform,
                         data_preprocessor=data_preprocessor, init_cfg=init_cfg,
                         depth_loss=depth_loss)
        self.bev_backbone = MODELS.build(bev_backbone) if bev_backbone is not None else None
        self.bev_neck = MODELS.build(bev_neck) if bev_neck is not None else None
        bbox_head = dict(bbox_head)
        if train_cfg is not None:
            bbox_head['train_cfg'] = train_cfg
        if test_cfg is not None:
            bbox_head['test_cfg'] = test_cfg
        self.bbox_head = MODELS.build(bbox_head)
        self.seg_decoder = MODELS.build(seg_decoder) if seg_decoder is not None else None
        self.seg_head = MODELS.build(seg_head) if seg_head is not None else None
        self.train_cfg = train_cfg
        self.test_cfg = test_cfg
        bev_range = getattr(self.view_transform, 'bev_range', None)
        if bev_range is not None:
            # with a BEV encoder the head's stride is the encoder's: checked at run time
            check_head_grid(self.bbox_head, bev_range,
                            getattr(self.view_transform, 'output_size', None)
                            if self.bev_backbone is None else None)

    def init_weights(self) -> None:
        """mmengine initialisation, then the heatmap prior of CenterHead-style heads.

        mmengine only descends through children that have ``init_weights``; mmdet3d's
        ``CenterHead`` keeps its ``SeparateHead`` s in a plain ``nn.ModuleList``, so their
        ``init_weights`` never runs (mmdetection3d issue #1554) and the heatmap bias stays
        random instead of ``init_bias`` (-2.19, a 10 % prior). We set only that bias, as the
        original CenterPoint does, and not the ``fan_out`` Kaiming init that ``SeparateHead``
        would also apply: on the final 1-channel convs it gives logits of std ~8.
        """
        super().init_weights()
        for module in self.bbox_head.modules():
            bias = getattr(module, 'init_bias', None)
            heatmap = getattr(module, 'heatmap', None)
            if bias is not None and isinstance(heatmap, nn.Sequential) and \
                    getattr(heatmap[-1], 'bias', None) is not None:
                nn.init.constant_(heatmap[-1].bias, float(bias))

    # -- features ---------------------------------------------------------------------------
    def encode_bev(self, bev: Tensor) -> list[Tensor]:
        """BEV encoder: ``bev_backbone`` then ``bev_neck``.

        Args:
            bev (Tensor[B, C_bev, H_bev, W_bev]).

        Returns:
            list of (B, C_l, H_l, W_l) maps for the head (``[bev]`` without an encoder).
        """
        if self.bev_backbone is None:
            return [bev]
        feats = self.bev_backbone(bev)
        if self.bev_neck is not None:
            feats = self.bev_neck(feats)
        if isinstance(feats, Tensor):
            return [feats]
        return list(feats)

    def extract_feat(self, batch_inputs_dict: dict, batch_data_samples: Sequence
                     ) -> tuple[list[Tensor], Tensor, ViewTransformAux]:
        """Head features, the view transformer's BEV and its aux.

        Returns:
            ``(feats, bev, aux)``: the list of maps for ``bbox_head``,
            Tensor[B, C_bev, H_bev, W_bev] and the :class:`..structures.ViewTransformAux`.
        """
        bev, aux = self.extract_bev_feat(batch_inputs_dict, batch_data_samples)
        feats = self.encode_bev(bev)
        self._check_feature_grid(feats)
        return feats, bev, aux

    def _check_feature_grid(self, feats: list[Tensor]) -> None:
        # A CenterHead whose grid disagrees with the features would gather targets at wrong
        # pixels silently; fail loudly instead.
        cfg = getattr(self.bbox_head, 'train_cfg', None) or {}
        grid, factor = cfg.get('grid_size'), cfg.get('out_size_factor')
        if grid is None or factor is None or not feats:
            return
        want = (int(grid[1]) // int(factor), int(grid[0]) // int(factor))
        got = tuple(feats[0].shape[-2:])
        if got != want:
            raise ValueError(f'GaussianLSSBEVDet: the head gets {got} (H, W) BEV maps but its '
                             f'train_cfg grid_size {list(grid)[:2]} // out_size_factor {factor} '
                             f'expects {want}; make the BEV encoder strides and the head agree')

    def _seg_preds(self, bev: Tensor) -> dict[str, Tensor]:
        x = self.seg_decoder(bev) if self.seg_decoder is not None else bev
        return self.seg_head(x)

    def _forward(self, batch_inputs_dict: dict, batch_data_samples: Sequence | None = None,
                 **kwargs) -> Any:
        """Raw head outputs (``bbox_head(feats)``; with a seg head, a dict of both)."""
        samples = self._check_samples(batch_data_samples)
        feats, bev, _ = self.extract_feat(batch_inputs_dict, samples)
        out = self.bbox_head(feats)
        if self.seg_head is None:
            return out
        return dict(det=out, seg=self._seg_preds(bev))

    # -- modes ------------------------------------------------------------------------------
    def loss(self, batch_inputs_dict: dict, batch_data_samples: Sequence,
             **kwargs) -> dict[str, Tensor]:
        """Losses of the detection head (and of the segmentation head, and ``loss_depth``
        with ``depth_loss``), plus logged
        view-transformer statistics (keys without ``loss``, no gradient)."""
        for i, s in enumerate(batch_data_samples):
            if 'gt_instances_3d' not in s:
                raise KeyError(f'GaussianLSSBEVDet: data sample {i} has no gt_instances_3d; '
                               'load the boxes (LoadGaussianLSSAnnotations3D) and pack '
                               "gt_bboxes_3d/gt_labels_3d (PackGaussianLSSInputs keys)")
        feats, bev, aux = self.extract_feat(batch_inputs_dict, batch_data_samples)
        losses = dict(self.bbox_head.loss(feats, batch_data_samples))
        if self.seg_head is not None:
            seg_losses = self.seg_head.loss(self._seg_preds(bev), batch_data_samples)
            clash = sorted(set(seg_losses) & set(losses))
            if clash:
                raise KeyError(f'GaussianLSSBEVDet: detection and segmentation losses share '
                               f'the names {clash}')
            losses.update(seg_losses)
        losses.update(self.depth_losses(aux, batch_data_samples))
        losses.update(self.view_transform_log_values(aux, bev.device))
        return losses

    def predict(self, batch_inputs_dict: dict, batch_data_samples: Sequence,
                **kwargs) -> Sequence:
        """Data samples with ``pred_instances_3d`` (9-dim LiDAR boxes in the original frame),
        an empty ``pred_instances`` and, with a segmentation head, ``pred_bev``."""
        return self.predict_with_aux(batch_inputs_dict, batch_data_samples)[0]

    def predict_with_aux(self, batch_inputs_dict: dict, batch_data_samples: Sequence
                         ) -> tuple[Sequence, ViewTransformAux]:
        """:meth:`predict`'s data samples and the view transformer's aux of the forward."""
        feats, bev, aux = self.extract_feat(batch_inputs_dict, batch_data_samples)
        results = self.bbox_head.predict(feats, batch_data_samples)
        seg_preds = self._seg_preds(bev) if self.seg_head is not None else None
        return self.pack_predictions(batch_data_samples, results, seg_preds), aux

    def pack_predictions(self, batch_data_samples: Sequence, results: Sequence,
                         seg_preds: dict[str, Tensor] | None = None) -> Sequence:
        """The data samples of :meth:`predict` from the head's decoded boxes (``results``:
        one ``InstanceData(bboxes_3d, scores_3d, labels_3d)`` per sample, in the augmented
        frame) and the segmentation head's logits. Also what the ONNX Runtime evaluation
        (``gaussianlss_tools.deployment``) calls after decoding the exported head maps."""
        if len(results) != len(batch_data_samples):
            raise ValueError(f'GaussianLSSBEVDet: bbox_head.predict returned {len(results)} '
                             f'results for {len(batch_data_samples)} samples')
        out = []
        for i, (sample, res) in enumerate(zip(batch_data_samples, results)):
            boxes = res.bboxes_3d
            if not isinstance(boxes, LiDARInstance3DBoxes) or boxes.tensor.shape[-1] != 9:
                raise ValueError(f'GaussianLSSBEVDet: the head must predict 9-dim '
                                 f'LiDARInstance3DBoxes (x, y, z, dx, dy, dz, yaw, vx, vy) for '
                                 f'NuScenesMetric, got {type(boxes).__name__} of dim '
                                 f'{boxes.tensor.shape[-1]} for sample {i}')
            inst = InstanceData()
            inst.bboxes_3d = boxes_to_original_frame(boxes,
                                                     sample.metainfo.get('lidar_aug_matrix'))
            inst.scores_3d = res.scores_3d
            inst.labels_3d = res.labels_3d
            out.append(inst)
        samples = self.add_pred_to_datasample(batch_data_samples, data_instances_3d=out)
        if self.seg_head is not None and seg_preds is not None:
            for sample, pred in zip(samples, self.seg_head.predict(seg_preds)):
                sample.pred_bev = pred
        return samples
