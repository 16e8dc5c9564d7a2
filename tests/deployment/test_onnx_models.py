"""The segmentor and the BEVDet detector exported to ONNX and run in ONNX Runtime on the CPU
(randomly initialised, seeded; the tiny synthetic set): the ONNX checker, the outputs against
PyTorch eager on the same inputs (the custom node and, for blend='sum', the standard-operator
lowering), the dynamic batch, the decoded predictions and the tools' metrics."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from onnx_test_utils import need_custom_ops, need_onnx

REPO_CONFIGS = 'configs/quickstart'
SEG_CFG = f'{REPO_CONFIGS}/gaussianlss_tiny_cpu.py'
DET_CFG = f'{REPO_CONFIGS}/bevdet_quickstart_cpu.py'
TOL = 1e-4  # max abs difference of the logits / head maps to PyTorch eager


def _load(path, root, options=None):
    from projects.GaussianLSS.gaussianlss_tools import tool_utils
    return tool_utils.load_config(path, options, str(root) + '/')


def _model(cfg, seed=0):
    from projects.GaussianLSS.gaussianlss_tools import tool_utils
    torch.manual_seed(seed)
    return tool_utils.build_model(cfg)


def _inputs(model, cfg, batch_size):
    from projects.GaussianLSS.gaussianlss_tools.deployment import inputs_from_batch
    from projects.GaussianLSS.gaussianlss_tools import tool_utils
    batch = next(iter(tool_utils.build_loader(cfg, 'test', batch_size=batch_size)))
    with torch.no_grad():
        return inputs_from_batch(model, batch)


def _max_diffs(model, path, inputs):
    from projects.GaussianLSS.gaussianlss_tools.deployment.runtime import compare_with_eager
    return compare_with_eager(model, path, inputs, threads=1)


@pytest.fixture(scope='module')
def seg(tiny_nuscenes_root, tmp_path_factory):
    """The quickstart segmentor (alpha blending) exported at batch 2, custom node."""
    need_custom_ops()
    from projects.GaussianLSS.gaussianlss_tools.deployment import export_onnx
    cfg = _load(SEG_CFG, tiny_nuscenes_root)
    model = _model(cfg)
    inputs, _ = _inputs(model, cfg, 2)
    path = export_onnx(model, inputs, tmp_path_factory.mktemp('seg') / 'seg.onnx')
    return cfg, model, path


def test_segmentor_export_checker_metadata_and_graph(seg):
    import onnx

    from projects.GaussianLSS.gaussianlss_tools.deployment import INPUT_NAMES, read_metadata
    _, _, path = seg
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    meta = read_metadata(model)
    assert meta['kind'] == 'segmentor' and meta['splat'] == 'custom'
    assert meta['outputs'] == ['vehicle/seg', 'vehicle/center', 'vehicle/offset']
    assert [i.name for i in model.graph.input] == list(INPUT_NAMES)
    # one node per BEV scale of the view transformer (24, 48, 96), nothing else custom
    custom = [n for n in model.graph.node if n.domain == 'gaussian_lss']
    assert len(custom) == 3 and all(n.op_type == 'RasterizeBEVGaussians' for n in custom)
    assert not any(n.domain not in ('', 'gaussian_lss') for n in model.graph.node)
    for i in model.graph.input:
        assert i.type.tensor_type.shape.dim[0].dim_param == 'batch'


@pytest.mark.parametrize('batch_size', [1, 2, 3])
def test_segmentor_logits_match_eager_at_any_batch(seg, batch_size):
    cfg, model, path = seg
    inputs, _ = _inputs(model, cfg, batch_size)
    diffs = _max_diffs(model, path, inputs)
    assert set(diffs) == {'vehicle/seg', 'vehicle/center', 'vehicle/offset'}
    assert max(diffs.values()) < TOL, diffs


def test_sum_blend_segmentor_standard_lowering_matches_eager(tiny_nuscenes_root, tmp_path):
    need_onnx()
    import onnx

    from projects.GaussianLSS.gaussianlss_tools.deployment import export_onnx, read_metadata
    from projects.GaussianLSS.gaussianlss_tools.deployment.runtime import uses_custom_ops
    cfg = _load(SEG_CFG, tiny_nuscenes_root, {'model.view_transform.blend': 'sum'})
    model = _model(cfg)
    inputs, _ = _inputs(model, cfg, 2)
    path = export_onnx(model, inputs, tmp_path / 'std.onnx', splat='standard')
    proto = onnx.load(str(path))
    assert not uses_custom_ops(proto) and read_metadata(proto)['splat'] == 'standard'
    assert all(o.domain != 'gaussian_lss' for o in proto.opset_import)
    for bs in (2, 1):
        one, _ = _inputs(model, cfg, bs)
        diffs = _max_diffs(model, path, one)
        assert max(diffs.values()) < TOL, (bs, diffs)


def test_float32_export_has_no_float64_and_matches_eager(seg, tmp_path):
    """--float32 (for TensorRT, which has no float64 tensors): float32 matrix inputs, no
    float64 tensor, cast or constant left in the graph, and the logits within TOL of eager
    (which keeps its float64 geometry) at batches 2 and 1."""
    import onnx

    from projects.GaussianLSS.gaussianlss_tools.deployment import (export_onnx, has_float64,
                                                                   read_metadata)
    cfg, model, path64 = seg
    inputs, _ = _inputs(model, cfg, 2)
    assert has_float64(onnx.load(str(path64)))  # the default export: float64 geometry
    path = export_onnx(model, inputs, tmp_path / 'f32.onnx', float32=True)
    proto = onnx.load(str(path))
    assert not has_float64(proto) and read_metadata(proto)['float32'] is True
    types = {i.name: i.type.tensor_type.elem_type for i in proto.graph.input}
    assert types['lidar2img'] == onnx.TensorProto.FLOAT
    assert 'Cast' in {n.op_type for n in proto.graph.node}  # the casts stayed, to float
    for bs in (2, 1):
        one, _ = _inputs(model, cfg, bs)
        diffs = _max_diffs(model, path, one)
        assert max(diffs.values()) < TOL, (bs, diffs)


def test_standard_splat_of_an_alpha_model_is_a_clear_error(seg, tmp_path):
    from projects.GaussianLSS.gaussianlss_tools.deployment import export_onnx
    cfg, model, _ = seg
    inputs, _ = _inputs(model, cfg, 1)
    with pytest.raises(ValueError, match="only possible for blend='sum'.*blend='alpha'"):
        export_onnx(model, inputs, tmp_path / 'x.onnx', splat='standard')
    assert not (tmp_path / 'x.onnx').exists()


def test_detector_head_maps_and_boxes_match_eager(tiny_nuscenes_root, tmp_path):
    need_custom_ops()
    from projects.GaussianLSS.gaussianlss_tools.deployment import export_onnx, read_metadata
    from projects.GaussianLSS.gaussianlss_tools.deployment.runtime import OnnxPredictor
    from projects.GaussianLSS.gaussianlss_tools import tool_utils
    cfg = _load(DET_CFG, tiny_nuscenes_root)
    model = _model(cfg)
    inputs, _ = _inputs(model, cfg, 2)
    path = export_onnx(model, inputs, tmp_path / 'det.onnx')
    meta = read_metadata(path)
    assert meta['kind'] == 'detector'
    keys = {'reg', 'height', 'dim', 'rot', 'vel', 'heatmap'}
    assert {n.split('.', 1)[1] for n in meta['outputs']} == keys
    assert len(meta['outputs']) == 6 * len(model.bbox_head.task_heads)
    three, _ = _inputs(model, cfg, 3)
    diffs = _max_diffs(model, path, three)
    assert max(diffs.values()) < TOL, diffs
    # decoded in Python by the model's own CenterHead: the same boxes as model.predict
    batch = next(iter(tool_utils.build_loader(cfg, 'test', batch_size=2)))
    onnx_samples = OnnxPredictor(model, path, threads=1).predict(batch)
    with torch.no_grad():
        eager = model.test_step(batch)
    for a, b in zip(onnx_samples, eager):
        pa, pb = a.pred_instances_3d, b.pred_instances_3d
        assert abs(len(pa.scores_3d) - len(pb.scores_3d)) <= 1 and len(pb.scores_3d) > 0
        # the best 20 by score (a random model's scores nearly tie further down, where a
        # 1e-7 difference may reorder the top-k): the same scores, each box found in eager
        top = torch.argsort(pa.scores_3d, descending=True)[:20]
        ref = torch.sort(pb.scores_3d, descending=True).values[:len(top)]
        np.testing.assert_allclose(pa.scores_3d[top].numpy(), ref.numpy(), atol=1e-5)
        dist = torch.cdist(pa.bboxes_3d.tensor[top].double(),
                           pb.bboxes_3d.tensor.double(), p=float('inf'))
        assert float(dist.min(1).values.max()) < 1e-3


def test_tools_export_and_evaluate_with_the_metric_of_test_py(tiny_nuscenes_root, tmp_path,
                                                              capsys):
    """export_onnx.py + test_onnx.py against tools/test.py on one checkpoint: the same metric
    names, the same values (seg_prior 0.45 puts the random model's probabilities at the IoU
    thresholds, so the IoUs are not all 0 and a wrong pixel would show)."""
    need_custom_ops()
    from tools import test as test_tool
    from tools.deployment import export_onnx as export_tool
    from tools.deployment import test_onnx as onnx_tool
    opts = ['model.bev_head.seg_prior=0.45']
    cfg = _load(SEG_CFG, tiny_nuscenes_root, {'model.bev_head.seg_prior': 0.45})
    ckpt = tmp_path / 'random.pth'
    torch.save(dict(state_dict=_model(cfg).state_dict(), meta={}), ckpt)
    root = ['--data-root', str(tiny_nuscenes_root)]
    out = tmp_path / 'seg.onnx'
    res = export_tool.main([SEG_CFG, str(ckpt), '--out', str(out), '--threads', '1', *root,
                            '--cfg-options', *opts])
    assert max(res['max_abs_diff'].values()) < TOL
    got = onnx_tool.main([SEG_CFG, str(out), '--threads', '1', '--out-json',
                          str(tmp_path / 'onnx.json'), *root, '--cfg-options', *opts])
    printed = capsys.readouterr().out
    want = test_tool.main([SEG_CFG, str(ckpt), '--work-dir', str(tmp_path / 'wd'), *root,
                           '--cfg-options', *opts])
    assert set(got) == set(want) and 'vehicle/iou@0.50' in got
    assert 0 < want['vehicle/iou_max'] < 1
    for k in want:
        assert abs(got[k] - want[k]) <= 0.002, (k, got[k], want[k])
        assert f'{k}: ' in printed
    assert json.loads((tmp_path / 'onnx.json').read_text()) == got


def test_export_tool_refuses_standard_for_alpha_before_reading_data(tmp_path, capsys):
    from tools.deployment import export_onnx as export_tool
    with pytest.raises(ValueError, match="blend='sum'"):
        export_tool.main([SEG_CFG, 'none', '--out', str(tmp_path / 'x.onnx'), '--splat',
                          'standard', '--data-root', str(tmp_path / 'no_data_here')])
