"""The mmdet3d stack and the plugin's registration, as a user's config reaches them."""
import subprocess
import sys
import textwrap

import torch
from mmengine.config import Config
from mmengine.registry import init_default_scope
from mmengine.utils import import_modules_from_strings


def test_stack_imports_and_mmcv_ops_run():
    import mmdet3d.models  # noqa: F401
    from mmcv.ops import nms

    boxes = torch.tensor([[0., 0., 10., 10.], [1., 1., 11., 11.], [50., 50., 60., 60.]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    _, keep = nms(boxes, scores, iou_threshold=0.5)
    assert keep.tolist() == [0, 2]


def test_config_builds_plugin_module_through_custom_imports(repo_root):
    cfg = Config.fromfile(str(repo_root / 'tests/data/configs/align_concat_neck.py'))
    import_modules_from_strings(**cfg.custom_imports)
    init_default_scope(cfg.default_scope)
    from mmdet3d.registry import MODELS

    neck_cls = MODELS.get('AlignConcatNeck')
    assert neck_cls is not None
    assert neck_cls.__module__.startswith('projects.GaussianLSS.gaussianlss.necks')

    neck = MODELS.build(cfg.model)
    stride8 = torch.randn(2, 56, 28, 60)
    stride16 = torch.randn(2, 160, 14, 30)
    (out, ) = neck([stride8, stride16])
    assert out.shape == (2, 64, 28, 60)
    out.mean().backward()
    assert all(p.grad is not None for p in neck.parameters() if p.requires_grad)


def test_neck_rejects_mismatched_channels():
    from projects.GaussianLSS.gaussianlss.necks import AlignConcatNeck
    neck = AlignConcatNeck(in_channels=[56, 160], out_channels=8, num_convs=2)
    try:
        neck([torch.randn(1, 56, 8, 8), torch.randn(1, 100, 4, 4)])
    except ValueError as err:
        assert 'level 1 has 100 channels, in_channels says 160' in str(err)
    else:
        raise AssertionError('a level with the wrong channel count was accepted')


def test_neck_without_convs_is_the_concatenation():
    """num_convs=0 (the authors' neck): stride-8 level, then the stride-16 level upsampled
    bilinearly (align_corners=False, as their nn.Upsample), concatenated: no parameters."""
    import pytest
    import torch.nn.functional as F

    from projects.GaussianLSS.gaussianlss.necks import AlignConcatNeck
    neck = AlignConcatNeck(in_channels=[56, 160])
    assert neck.out_channels == 216 and not list(neck.parameters())
    s8, s16 = torch.randn(2, 56, 28, 60), torch.randn(2, 160, 14, 30)
    (out, ) = neck([s8, s16])
    up = F.interpolate(s16, scale_factor=2, mode='bilinear', align_corners=False)
    assert torch.equal(out, torch.cat([s8, up], dim=1))
    with pytest.raises(ValueError, match='out_channels is 128'):
        AlignConcatNeck(in_channels=[56, 160], out_channels=128)


def test_plugin_imports_without_compiled_ops(repo_root, tmp_path):
    # A user who has not built ops/_C (or a CPU-only machine without a toolchain) must
    # still be able to load every config: hide the extension and import the plugin.
    script = textwrap.dedent(f"""
        import sys, importlib.abc
        class HideExtension(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == 'gaussianlss_ops._C':
                    raise ImportError('simulated: gaussianlss_ops._C was not built')
                return None
        sys.meta_path.insert(0, HideExtension())
        sys.path.insert(0, {str(repo_root)!r})
        import projects.GaussianLSS.gaussianlss  # noqa: F401
        import gaussianlss_ops
        try:
            gaussianlss_ops.rasterize_bev_gaussians
        except Exception as err:
            raise SystemExit(f'accessing the op failed before its first call: {{err!r}}')
        print('imported')
    """)
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert 'imported' in result.stdout


def test_the_plugin_never_imports_the_tools_package(repo_root, tmp_path):
    """What a config imports (the plugin) holds only what a config builds: the analysis code
    the tools import (projects.GaussianLSS.gaussianlss_tools) stays out of it."""
    plugin = repo_root / 'projects' / 'GaussianLSS' / 'gaussianlss'
    naming = [str(p.relative_to(repo_root)) for p in plugin.rglob('*.py')
              if 'gaussianlss_tools import' in p.read_text()
              or 'import projects.GaussianLSS.gaussianlss_tools' in p.read_text()]
    assert not naming, naming
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(repo_root)!r})
        import projects.GaussianLSS.gaussianlss  # noqa: F401
        print(sorted(m for m in sys.modules if m.startswith('projects.GaussianLSS.gaussianlss_')))
    """)
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[-1] == '[]', result.stdout
