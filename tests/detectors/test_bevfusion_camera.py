"""GaussianLSSBEVFusionCamera: camera-only mmdet3d BEVFusion with GaussianLSSTransform.

Most tests need upstream mmdetection3d's ``projects/BEVFusion`` (not in the mmdet3d package):
set ``MMDET3D_ROOT`` to a checkout of mmdetection3d v1.4.0, or have ``projects.BEVFusion``
importable. Without either they skip (CI); a wrong ``MMDET3D_ROOT`` fails. The first test runs
everywhere: the plugin imports without upstream and a config naming the type gets the reason.

BEVFusion's package imports its compiled ops (``bev_pool_ext``, ``voxel_layer``) at import
time, and ``bev_pool_ext`` has only a CUDA build, so on a CPU-only machine
``import projects.BEVFusion.bevfusion`` fails before anything is registered. The camera-only
path never calls either op (GaussianLSSTransform splats with this project's op, and there is no
voxelization), so when an op's build is missing this module serves a stand-in module for it,
found only after the real import system fails (a meta-path finder appended last), whose every
function raises: a camera-only path that reached a CUDA op would fail here, not pass.
"""
from __future__ import annotations

import copy
import importlib.abc
import importlib.machinery
import importlib.util
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
CONFIG_DIR = REPO / 'configs' / 'bevfusion'
FULL = CONFIG_DIR / 'gaussianlss_bevfusion_camera_nus.py'
CPU = CONFIG_DIR / 'gaussianlss_bevfusion_camera_synthetic_cpu.py'
UPSTREAM_CONFIG = ('projects/BEVFusion/configs/'
                   'bevfusion_lidar-cam_voxel0075_second_secfpn_8xb4-cyclic-20e_nus-3d.py')
# BEVFusion's compiled ops: (module, folder of its build inside projects/BEVFusion/bevfusion)
CUDA_OPS = (('projects.BEVFusion.bevfusion.ops.bev_pool.bev_pool_ext', 'ops/bev_pool'),
            ('projects.BEVFusion.bevfusion.ops.voxel.voxel_layer', 'ops/voxel'))


def _upstream_root() -> Path | None:
    """The mmdetection3d checkout: ``MMDET3D_ROOT``, else where ``projects.BEVFusion`` is."""
    env = os.environ.get('MMDET3D_ROOT')
    if env:
        root = Path(env).expanduser().resolve()
        if not (root / 'projects' / 'BEVFusion' / 'bevfusion' / '__init__.py').is_file():
            pytest.fail(f'MMDET3D_ROOT={env} has no projects/BEVFusion/bevfusion: it must be '
                        f'the root of an mmdetection3d v1.4.0 checkout')
        return root
    try:
        spec = importlib.util.find_spec('projects.BEVFusion')
    except ImportError:
        spec = None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0]).parents[1]


class _MissingCudaOp(importlib.abc.Loader):
    """A module standing in for an unbuilt BEVFusion op: every function raises when called."""

    def create_module(self, spec):
        module = types.ModuleType(spec.name)

        def getattr_(attr):
            if attr.startswith('__'):
                raise AttributeError(attr)

            def op(*args, **kwargs):
                raise RuntimeError(f'{spec.name}.{attr} was called: BEVFusion\'s compiled op '
                                   f'is not built here (the test stands in for it because the '
                                   f'camera-only path must not reach it)')
            return op
        module.__getattr__ = getattr_
        return module

    def exec_module(self, module):
        pass


class _MissingCudaOpFinder(importlib.abc.MetaPathFinder):
    def __init__(self, names):
        self.names = set(names)

    def find_spec(self, name, path=None, target=None):
        if name in self.names:
            return importlib.machinery.ModuleSpec(name, _MissingCudaOp())
        return None


@pytest.fixture(scope='module')
def upstream():
    """Upstream BEVFusion and the detector registered; yields the checkout root and the ops
    the test stood in for."""
    root = _upstream_root()
    if root is None:
        pytest.skip("upstream mmdetection3d's projects/BEVFusion is not importable: set "
                    'MMDET3D_ROOT to an mmdetection3d v1.4.0 checkout to run this test')
    # appended, not prepended: only its projects/ joins the 'projects' namespace; the
    # checkout's mmdet3d/ source must not shadow the installed mmdet3d
    if str(root) not in sys.path:
        sys.path.append(str(root))
    package = root / 'projects' / 'BEVFusion' / 'bevfusion'
    missing = [name for name, folder in CUDA_OPS
               if not list((package / folder).glob(name.rsplit('.', 1)[1] + '*.so'))]
    finder = _MissingCudaOpFinder(missing)
    sys.meta_path.append(finder)  # after the real finders: a built op is always the one used
    try:
        import projects.BEVFusion.bevfusion  # noqa: F401

        # registers the class (replacing the "not importable" builder if the plugin was
        # imported before the checkout was on the path)
        from projects.GaussianLSS.gaussianlss.detectors.bevfusion_camera import \
            GaussianLSSBEVFusionCamera  # noqa: F401
        yield root, missing
    finally:
        sys.meta_path.remove(finder)


@pytest.fixture
def mmdet3d_root_env(upstream, monkeypatch):
    monkeypatch.setenv('MMDET3D_ROOT', str(upstream[0]))  # what the configs inherit from
    return upstream[0]


def _load(path: Path):
    from mmengine.config import Config
    return Config.fromfile(str(path))


def test_plugin_imports_without_upstream_and_the_type_names_the_reason(tmp_path):
    """Runs everywhere (a fresh interpreter with projects.BEVFusion hidden)."""
    script = textwrap.dedent(f"""
        import sys, importlib.abc
        class HideUpstream(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == 'projects.BEVFusion' or name.startswith('projects.BEVFusion.'):
                    raise ImportError('simulated: no mmdetection3d checkout on the path')
                return None
        sys.meta_path.insert(0, HideUpstream())
        sys.path.insert(0, {str(REPO)!r})
        from projects.GaussianLSS.gaussianlss import detectors
        assert detectors.BEVFUSION_IMPORT_ERROR is not None
        from mmdet3d.registry import MODELS
        try:
            MODELS.build(dict(type='GaussianLSSBEVFusionCamera'))
        except ImportError as err:
            print('ERROR:', err)
        else:
            raise SystemExit('built without upstream BEVFusion')
    """)
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            cwd=tmp_path, env={**os.environ, 'OMP_NUM_THREADS': '1'})
    assert result.returncode == 0, result.stderr[-3000:]
    message = result.stdout.split('ERROR:', 1)[1]
    assert 'simulated: no mmdetection3d checkout' in message
    assert 'mmdetection3d' in message and 'v1.4.0' in message and 'PYTHONPATH' in message


def test_config_is_bevfusions_with_the_camera_branch_only(mmdet3d_root_env):
    """The config is upstream's camera-LiDAR config but for the detector type, the LiDAR
    branch, the fuser, the view transformer and the BEV encoder's input channels."""
    from mmdet3d.registry import MODELS

    cfg = _load(FULL)
    base = _load(mmdet3d_root_env / UPSTREAM_CONFIG)
    assert cfg.custom_imports.imports == ['projects.BEVFusion.bevfusion',
                                          'projects.GaussianLSS.gaussianlss']
    m = cfg.model
    assert m.type == 'GaussianLSSBEVFusionCamera'
    assert m.pts_voxel_encoder is None and m.pts_middle_encoder is None
    assert m.fusion_layer is None and m.data_preprocessor.voxelize_cfg is None
    for key in ('img_backbone', 'img_neck', 'pts_neck', 'bbox_head'):
        assert m[key] == base.model[key], key
    assert m.img_neck.type == 'GeneralizedLSSFPN' and m.bbox_head.type == 'TransFusionHead'
    assert {k: v for k, v in m.pts_backbone.items() if k != 'in_channels'} == \
        {k: v for k, v in base.model.pts_backbone.items() if k != 'in_channels'}
    for key in ('train_dataloader', 'val_dataloader', 'test_dataloader', 'optim_wrapper',
                'param_scheduler', 'train_cfg'):
        assert cfg[key] == base[key], key
    # upstream's metric in the subclass that survives an empty submission
    for key in ('val_evaluator', 'test_evaluator'):
        assert cfg[key] == dict(base[key], type='GaussianLSSNuScenesMetric'), key
    # upstream's hooks plus ours that put the submission under the work dir and stop on a
    # non-finite loss
    assert cfg.default_hooks == dict(
        base.default_hooks, results_dir=dict(type='GaussianLSSResultsDirHook'),
        non_finite_loss=dict(type='GaussianLSSNonFiniteLossHook', skip_step=False))
    vt = m.view_transform
    assert vt.type == 'GaussianLSSTransform' and vt.bev_layout == 'xy'
    assert tuple(vt.bev_range) == (-54.0, -54.0, 54.0, 54.0) and tuple(vt.bev_scales) == (180, )
    assert vt.in_channels == m.img_neck.out_channels
    assert m.pts_backbone.in_channels == vt.out_channels
    for head_cfg in (m.bbox_head.train_cfg, m.bbox_head.test_cfg):
        grid = [g // head_cfg.out_size_factor for g in head_cfg.grid_size[:2]]
        assert grid == [180, 180]
    final = [t.final_dim for t in cfg.train_pipeline if t.type == 'ImageAug3D']
    assert [tuple(f) for f in final] == [tuple(vt.image_size)]
    # the full model builds (random Swin-T: its pretrained weights are not fetched here)
    m = copy.deepcopy(m)
    m.img_backbone.init_cfg = None
    model = MODELS.build(m)
    assert model.camera_only and model.pts_voxel_layer is None
    assert type(model).__mro__[1].__module__ == 'projects.BEVFusion.bevfusion.bevfusion'
    assert model.view_transform.output_size == (180, 180)


def _train_batch(cfg, root: Path):
    from mmdet3d.registry import DATASETS
    from mmengine.dataset import pseudo_collate

    ds_cfg = copy.deepcopy(cfg.train_dataloader.dataset.dataset)  # inside CBGSDataset
    ds_cfg.data_root = str(root) + '/'
    dataset = DATASETS.build(ds_cfg)
    return pseudo_collate([dataset[0]])


def test_one_training_step_on_bevfusions_pipeline(mmdet3d_root_env, tiny_nuscenes_root,
                                                  monkeypatch):
    """A sample of the tiny synthetic set through BEVFusion's own train pipeline, one loss and
    backward: finite loss, every view-transformer parameter gets a gradient; the LiDAR points
    are loaded by the pipeline but no LiDAR module exists."""
    from mmdet3d.registry import MODELS

    cfg = _load(CPU)
    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    model.train()
    assert model.pts_voxel_encoder is None and model.pts_middle_encoder is None
    data = model.data_preprocessor(_train_batch(cfg, tiny_nuscenes_root), True)
    assert data['inputs']['imgs'].shape[-2:] == (64, 192)
    assert len(data['data_samples'][0].gt_instances_3d) > 0  # something to learn from
    # what the view transformer gets and returns (upstream's call), and the aux of its lift
    vt = model.view_transform
    calls, lifted = [], []
    handle = vt.register_forward_hook(lambda m, args, out: calls.append((args, out)))
    lift = vt.lift
    monkeypatch.setattr(vt, 'lift', lambda x, rays: lifted.append(lift(x, rays)) or lifted[-1])
    try:
        losses = model(**data, mode='loss')
    finally:
        handle.remove()
    assert {'loss_heatmap', 'layer_-1_loss_cls', 'layer_-1_loss_bbox'} <= set(losses)
    loss, _ = model.parse_losses(losses)
    assert torch.isfinite(loss), losses
    loss.backward()
    vt_params = [(n, p) for n, p in model.view_transform.named_parameters() if p.requires_grad]
    no_grad = [n for n, p in vt_params if p.grad is None]
    assert vt_params and not no_grad, no_grad
    assert sum(float(p.grad.abs().sum()) for _, p in vt_params) > 0
    assert model.img_backbone.conv1.weight.grad is not None
    # upstream's eight-argument call, the matrices in float64 (not the image dtype), the BEV
    # alone back; behind the adapter the shared forward ran the splatting op (its counts)
    assert len(calls) == 1 and len(calls[0][0]) == 8
    args, bev = calls[0]
    assert all(t.dtype == torch.float64 for t in args[2:7])
    assert isinstance(bev, torch.Tensor) and bev.shape[-2:] == (180, 180)
    assert len(lifted) == 1 and lifted[0][1].num_gaussians is not None


def test_the_grid_readme_once_showed_is_rejected_with_the_reason(
        mmdet3d_root_env, tiny_nuscenes_root):
    """+-51.2 m (the old README grid) disagrees with the head's range at construction; +-54 m
    on 128 x 128 fails at the first forward naming both grids, not deep in the head."""
    from mmdet3d.registry import MODELS

    cfg = _load(CPU)
    wrong_range = copy.deepcopy(cfg.model)
    wrong_range.view_transform.update(bev_range=(-51.2, -51.2, 51.2, 51.2), bev_scales=(128, ))
    with pytest.raises(ValueError, match='bev_range'):
        MODELS.build(wrong_range)
    wrong_size = copy.deepcopy(cfg.model)
    wrong_size.view_transform.bev_scales = (128, )
    model = MODELS.build(wrong_size)
    data = model.data_preprocessor(_train_batch(cfg, tiny_nuscenes_root), True)
    with pytest.raises(ValueError, match=r'\(128, 128\) map.*expects \(180, 180\)'):
        model(**data, mode='loss')


@pytest.mark.parametrize('change, message', [
    (dict(pts_voxel_encoder=dict(type='HardSimpleVFE', num_features=5)), 'pts_middle_encoder'),
    (dict(fusion_layer=dict(type='ConvFuser', in_channels=[80, 256], out_channels=256)),
     'fusion_layer=None'),
    (dict(data_preprocessor=dict(type='Det3DDataPreprocessor', voxelize_cfg=dict())),
     'voxelize_cfg=None'),
    (dict(view_transform=None), 'view_transform'),
])
def test_inconsistent_branches_are_named(mmdet3d_root_env, change, message):
    from mmdet3d.registry import MODELS

    cfg = copy.deepcopy(_load(CPU).model)
    cfg.update(change)
    with pytest.raises(ValueError, match=message):
        MODELS.build(cfg)


def test_with_the_lidar_branch_it_is_upstreams_constructor(mmdet3d_root_env):
    """Given BEVFusion's LiDAR keys the subclass is upstream's BEVFusion: its voxel layer and
    sparse encoder are built (running them needs CUDA sparse convolution, not tested here)."""
    from mmdet3d.registry import MODELS

    base = _load(mmdet3d_root_env / UPSTREAM_CONFIG).model
    base.type = 'GaussianLSSBEVFusionCamera'
    base.img_backbone.init_cfg = None
    model = MODELS.build(base)
    assert not model.camera_only
    assert type(model.pts_voxel_layer).__name__ == 'Voxelization'
    assert type(model.pts_middle_encoder).__name__ == 'BEVFusionSparseEncoder'
    assert type(model.fusion_layer).__name__ == 'ConvFuser'
