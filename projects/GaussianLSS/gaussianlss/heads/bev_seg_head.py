"""BEV segmentation heads of GaussianLSS: per object group segmentation, centerness and offset,
and one channel per map layer, with their losses.

Every task has its own small tower, ``3x3 conv - BN - ReLU - 1x1 conv`` (the official
multi-head layout). Outputs, for each object group ``g`` (e.g. 'vehicle') of ``groups``::

    '{g}/seg'     (B, 1, H, W) logits        target gt_bev.seg[g]      loss_seg (focal)
    '{g}/center'  (B, 1, H, W) logits        target gt_bev.center[g]   loss_center (L2 on sigmoid)
    '{g}/offset'  (B, 2, H, W) BEV pixels    target gt_bev.offset[2g:2g+2]  loss_offset (L1)
    'map'         (B, L, H, W) logits        target gt_bev.map[layers] loss_map per layer

The map layers share one tower with L output channels (``map_towers='shared'``, default), or
each layer ``m`` has its own tower (``'per_layer'``, the authors' ``multi_head`` for their map
run), built like the group towers, with the output ``'map/{m}'`` (B, 1, H, W) instead of
``'map'``; losses (``loss_map_{m}``) and predictions (``map`` (L, H, W)) are the same.

Ground-truth channels are found by name in each sample's ``bev_target_groups`` /
``bev_map_layers`` (so a head may predict a subset of the packed targets). With
``min_visibility`` >= 2 the pixels of objects whose nuScenes visibility token is lower are
ignored by the group's three losses (:func:`..losses.visibility_valid_mask`); a dict gives each
group its own token (an all-classes model: vehicles unfiltered, pedestrians at 2).

The offset L1 is a masked mean over the pixels of ``offset_region``: with ``'all'`` (the
official loss) every pixel the visibility mask keeps, where the target is 0 outside the objects,

.. math::

    L_{off} = w \\frac{\\sum_{p, i} m_p |\\hat o_{i,p} - o_{i,p}|}{\\max(2 \\sum_p m_p, \\epsilon)}

(``m_p`` = visibility mask, 1 everywhere without visibility filtering; ``i`` = the two
components); with ``'objects'`` ``m_p`` is further restricted to ``seg_p = 1``.
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
from mmcv.cnn import ConvModule
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from mmengine.structures import PixelData
from torch import Tensor, nn

from ..losses import check_min_visibility, min_visibility_for, visibility_valid_mask
from ..weight_init import check_conv_init, reset_convs_to_pytorch_default

__all__ = ['GaussianLSSBEVSegHead', 'OFFSET_REGIONS', 'MAP_TOWERS']

OFFSET_REGIONS = ('all', 'objects')
MAP_TOWERS = ('shared', 'per_layer')


def _tower(in_channels: int, mid_channels: int, out_channels: int, norm_cfg: dict) -> nn.Module:
    return nn.Sequential(
        ConvModule(in_channels, mid_channels, 3, padding=1, norm_cfg=norm_cfg,
                   act_cfg=dict(type='ReLU')),
        nn.Conv2d(mid_channels, out_channels, 1))


def _metainfo(sample, key: str) -> list:
    value = sample.metainfo.get(key)
    if value is None:
        raise KeyError(f'GaussianLSSBEVSegHead: data sample metainfo has no {key!r}; pack the '
                       'targets with GaussianLSSBEVTargets / GaussianLSSMapLayers and '
                       'PackGaussianLSSInputs')
    return list(value)


@MODELS.register_module()
class GaussianLSSBEVSegHead(BaseModule):
    """Segmentation / centerness / offset heads per object group plus a map-layer head.

    Args:
        in_channels: channels of the decoder output.
        groups: object groups to predict, names of ``bev_target_groups`` (e.g.
            ``('vehicle',)``); empty for a map-only head.
        map_layers: map layers to predict, names of ``bev_map_layers``; empty for none.
        map_towers: ``'shared'`` (one tower, L channels; default) or ``'per_layer'`` (one
            tower per map layer, as the authors' multi-head).
        with_seg: build the segmentation head of each group.
        with_center: build the centerness head of each group.
        with_offset: build the offset head of each group.
        head_channels: width of each tower's 3x3 conv (default ``in_channels``).
        min_visibility: visibility filtering of the object losses (0: off; 2: GaussianLSS),
            one int for every group or a dict ``{group: int}`` (groups left out: 0).
        offset_region: pixels of the offset loss, ``'all'`` (every pixel the visibility mask
            keeps, as the official loss; default) or ``'objects'`` (object pixels only).
        seg_prior: initial foreground probability of the group segmentation/centerness
            logits (bias ``-log((1 - p) / p)``); None keeps the layers' own initialisation
            (PyTorch's default for the 1x1 output conv, as the authors' code).
        loss_seg: segmentation loss config (``GaussianLSSFocalLoss``, weight 1).
        loss_center: centerness loss config (``GaussianLSSCenternessLoss``, weight 2).
        loss_offset: offset loss config (``GaussianLSSOffsetLoss``, weight 0.1).
        loss_map: map-layer loss config, applied per layer (``GaussianLSSFocalLoss``).
        norm_cfg: normalisation of the towers.
        init_cfg: mmengine init config.
        conv_init: ``'mmcv'`` (default: ConvModule's Kaiming fan-out for the towers' 3x3
            convs) or ``'pytorch'``: every convolution reset to PyTorch's default in
            ``init_weights`` (before ``seg_prior``), as the authors' ``SegHead``
            (:mod:`..weight_init`).
    """

    def __init__(self, in_channels: int = 128, groups: Sequence[str] = ('vehicle',),
                 map_layers: Sequence[str] = (), map_towers: str = 'shared',
                 with_seg: bool = True,
                 with_center: bool = True, with_offset: bool = True,
                 head_channels: int | None = None,
                 min_visibility: int | dict[str, int] = 0,
                 offset_region: str = 'all',
                 seg_prior: float | None = 0.01,
                 loss_seg: dict = dict(type='GaussianLSSFocalLoss', loss_weight=1.0),
                 loss_center: dict = dict(type='GaussianLSSCenternessLoss', loss_weight=2.0),
                 loss_offset: dict = dict(type='GaussianLSSOffsetLoss', loss_weight=0.1),
                 loss_map: dict = dict(type='GaussianLSSFocalLoss', loss_weight=1.0),
                 norm_cfg: dict = dict(type='BN'), init_cfg=None,
                 conv_init: str = 'mmcv') -> None:
        super().__init__(init_cfg=init_cfg)
        self.conv_init = check_conv_init(conv_init, init_cfg, 'GaussianLSSBEVSegHead')
        self.groups = tuple(groups)
        self.map_layers = tuple(map_layers)
        tasks = (('seg', with_seg), ('center', with_center), ('offset', with_offset))
        self.tasks = tuple(t for t, on in tasks if on) if self.groups else ()
        if not self.tasks and not self.map_layers:
            raise ValueError('GaussianLSSBEVSegHead: nothing to predict; give groups with at '
                             'least one of with_seg/with_center/with_offset, or map_layers')
        if len(set(self.groups)) != len(self.groups) or \
                len(set(self.map_layers)) != len(self.map_layers):
            raise ValueError(f'GaussianLSSBEVSegHead: duplicate names in groups {self.groups} '
                             f'or map_layers {self.map_layers}')
        self.min_visibility = check_min_visibility(min_visibility, 'GaussianLSSBEVSegHead',
                                                   self.groups)
        if offset_region not in OFFSET_REGIONS:
            raise ValueError(f'offset_region must be one of {OFFSET_REGIONS}, '
                             f'got {offset_region!r}')
        self.offset_region = offset_region
        if map_towers not in MAP_TOWERS:
            raise ValueError(f'map_towers must be one of {MAP_TOWERS}, got {map_towers!r}')
        self.map_towers = map_towers
        mid = int(head_channels or in_channels)
        # tower name -> output channels; '__' becomes '/' in the output keys
        towers = {f'{g}__{task}': 2 if task == 'offset' else 1
                  for g in self.groups for task in self.tasks}
        if self.map_layers and map_towers == 'per_layer':
            towers.update({f'map__{m}': 1 for m in self.map_layers})
        elif self.map_layers:
            towers['map'] = len(self.map_layers)
        self.heads = nn.ModuleDict(
            {name: _tower(in_channels, mid, c, norm_cfg) for name, c in towers.items()})
        self.seg_prior = seg_prior
        self.loss_seg = MODELS.build(loss_seg) if 'seg' in self.tasks else None
        self.loss_center = MODELS.build(loss_center) if 'center' in self.tasks else None
        self.loss_offset = MODELS.build(loss_offset) if 'offset' in self.tasks else None
        self.loss_map = MODELS.build(loss_map) if self.map_layers else None

    def init_weights(self) -> None:
        super().init_weights()
        if self.conv_init == 'pytorch':
            reset_convs_to_pytorch_default(self)
        if self.seg_prior is None:
            return
        if not 0 < self.seg_prior < 1:
            raise ValueError(f'seg_prior must be in (0, 1), got {self.seg_prior}')
        bias = -math.log((1 - self.seg_prior) / self.seg_prior)
        for g in self.groups:
            for task in ('seg', 'center'):
                if task in self.tasks:
                    nn.init.constant_(self.heads[f'{g}__{task}'][-1].bias, bias)

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        """Args:
            x: (B, C, H, W) decoded BEV features.

        Returns:
            dict with ``'{g}/seg'``, ``'{g}/center'`` (B, 1, H, W) logits, ``'{g}/offset'``
            (B, 2, H, W) pixels for each group and task, and ``'map'`` (B, L, H, W) logits
            (``'map/{m}'`` (B, 1, H, W) per layer with ``map_towers='per_layer'``).
        """
        out = {}
        for name, tower in self.heads.items():
            out[name.replace('__', '/')] = tower(x)
        return out

    def _map_logits(self, preds: dict[str, Tensor]) -> Tensor:
        """(B, L, H, W) map logits in ``map_layers`` order, from either tower layout."""
        if self.map_towers == 'per_layer':
            return torch.cat([preds[f'map/{m}'] for m in self.map_layers], dim=1)
        return preds['map']

    # -- targets ----------------------------------------------------------------------------
    def _targets(self, data_samples: Sequence, shape, device) -> dict[str, Tensor]:
        tg: dict[str, list] = {}
        for s in data_samples:
            if 'gt_bev' not in s:
                raise KeyError('GaussianLSSBEVSegHead: data sample has no gt_bev')
            gt = s.gt_bev
            if tuple(gt.shape) != tuple(shape):
                raise ValueError(f'GaussianLSSBEVSegHead: predictions are {tuple(shape)} but '
                                 f'gt_bev is {tuple(gt.shape)}; the view transformer grid and '
                                 'GaussianLSSBEVTargets must agree')
            if self.groups:
                names = _metainfo(s, 'bev_target_groups')
                missing = [g for g in self.groups if g not in names]
                if missing:
                    raise KeyError(f'GaussianLSSBEVSegHead: groups {missing} are not among the '
                                   f'targets {names}')
                idx = [names.index(g) for g in self.groups]
                tg.setdefault('seg', []).append(gt.seg[idx])
                tg.setdefault('center', []).append(gt.center[idx])
                off = gt.offset.reshape(len(names), 2, *gt.offset.shape[-2:])
                tg.setdefault('offset', []).append(off[idx])
                if any(min_visibility_for(self.min_visibility, g) > 1 for g in self.groups):
                    if 'visibility' not in gt:
                        raise KeyError('GaussianLSSBEVSegHead: min_visibility needs '
                                       'gt_bev.visibility')
                    tg.setdefault('visibility', []).append(gt.visibility[idx])
            if self.map_layers:
                layers = _metainfo(s, 'bev_map_layers')
                missing = [m for m in self.map_layers if m not in layers]
                if missing or 'map' not in gt:
                    raise KeyError(f'GaussianLSSBEVSegHead: map layers {missing or "all"} are '
                                   f'missing from the targets (bev_map_layers={layers})')
                tg.setdefault('map', []).append(gt.map[[layers.index(m)
                                                        for m in self.map_layers]])
        return {k: torch.stack(v).to(device) for k, v in tg.items()}

    def loss(self, preds: dict[str, Tensor], data_samples: Sequence) -> dict[str, Tensor]:
        """Losses of every configured task.

        Args:
            preds: output of :meth:`forward`.
            data_samples: B data samples with ``gt_bev``.

        Returns:
            ``loss_{g}_seg``, ``loss_{g}_center``, ``loss_{g}_offset`` per group and
            ``loss_map_{layer}`` per map layer (each already weighted).
        """
        any_pred = next(iter(preds.values()))
        t = self._targets(data_samples, any_pred.shape[-2:], any_pred.device)
        losses = {}
        for i, g in enumerate(self.groups):
            min_vis = min_visibility_for(self.min_visibility, g)
            if min_vis > 1:
                valid = visibility_valid_mask(t['visibility'][:, i:i + 1], min_vis)
            else:
                valid = None
            seg_t = t['seg'][:, i:i + 1].float()
            if 'seg' in self.tasks:
                losses[f'loss_{g}_seg'] = self.loss_seg(preds[f'{g}/seg'], seg_t, valid)
            if 'center' in self.tasks:
                losses[f'loss_{g}_center'] = self.loss_center(
                    preds[f'{g}/center'], t['center'][:, i:i + 1].float(), valid)
            if 'offset' in self.tasks:
                if self.offset_region == 'objects':
                    region = seg_t > 0.5
                    if valid is not None:
                        region = region & valid
                else:  # 'all': every kept pixel, the target is 0 off the objects
                    region = valid
                losses[f'loss_{g}_offset'] = self.loss_offset(
                    preds[f'{g}/offset'], t['offset'][:, i].float(), region)
        if self.map_layers:
            map_logits = self._map_logits(preds)
        for j, layer in enumerate(self.map_layers):
            losses[f'loss_map_{layer}'] = self.loss_map(map_logits[:, j:j + 1],
                                                        t['map'][:, j:j + 1].float())
        return losses

    def predict(self, preds: dict[str, Tensor]) -> list[PixelData]:
        """Probabilities per sample.

        Returns:
            B ``PixelData`` with ``seg``/``center`` (G, H, W) sigmoid probabilities and
            ``offset`` (2G, H, W) pixels for the tasks present, ``map`` (L, H, W)
            probabilities, and metainfo ``groups``, ``map_layers``.
        """
        b = next(iter(preds.values())).shape[0]
        fields: dict[str, Tensor] = {}
        for task in self.tasks:
            maps = [preds[f'{g}/{task}'] for g in self.groups]
            cat = torch.cat(maps, dim=1)
            fields[task] = cat if task == 'offset' else cat.sigmoid()
        if self.map_layers:
            fields['map'] = self._map_logits(preds).sigmoid()
        return [PixelData(metainfo=dict(groups=list(self.groups),
                                        map_layers=list(self.map_layers)),
                          **{k: v[i].detach() for k, v in fields.items()}) for i in range(b)]
