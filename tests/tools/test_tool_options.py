"""The command line that tools/train.py and tools/test.py share with mmdet3d's: --data-root,
test.py's --show-dir/--score-thr (our BEV drawing, no open3d), and --amp without a GPU."""
from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BEVDET = REPO / 'configs' / 'quickstart' / 'bevdet_quickstart_cpu.py'
NO_WORKERS = [f'{s}_dataloader.{k}' for s in ('train', 'val', 'test')
              for k in ('num_workers=0', 'persistent_workers=False')]


def _tool_utils():
    from projects.GaussianLSS.gaussianlss_tools import tool_utils
    return tool_utils


def test_data_root_moves_datasets_evaluators_and_map_stages():
    tool_utils = _tool_utils()
    cfg = tool_utils.runner_config(
        str(REPO / 'configs' / 'detection' / 'gaussianlss_r50_256x704_bevdet_vehicle-map_nus.py'),
        'none', None, None, data_root='/mnt/nus')
    assert cfg.data_root == '/mnt/nus/'
    for split in ('train', 'val', 'test'):
        ds = cfg[f'{split}_dataloader'].dataset
        assert ds.data_root == '/mnt/nus/'
        assert not ds.ann_file.startswith('/')  # relative to data_root: unchanged
        maps = [s for s in ds.pipeline if s.type == 'GaussianLSSMapLayers']
        assert maps and all(s.data_root == '/mnt/nus/' for s in maps)
    nus = cfg.test_evaluator[0]
    assert (nus.data_root, nus.ann_file) == ('/mnt/nus/', '/mnt/nus/nuscenes_infos_val.pkl')


def test_data_root_leaves_paths_outside_the_old_root():
    from mmengine.config import Config

    cfg = Config(dict(
        data_root='data/nuscenes/',
        train_dataloader=dict(dataset=dict(type='CBGSDataset', dataset=dict(
            type='X', data_root='data/nuscenes/', ann_file='infos.pkl'))),
        test_evaluator=dict(type='NuScenesMetric', ann_file='./data/nuscenes/sub/val.pkl',
                            data_root='/elsewhere/nus')))
    changed = _tool_utils().set_data_root(cfg, '/new')
    assert cfg.train_dataloader.dataset.dataset.data_root == '/new/'  # inside a wrapper
    assert cfg.test_evaluator.ann_file == '/new/sub/val.pkl'
    assert cfg.test_evaluator.data_root == '/elsewhere/nus'
    assert changed == ['train_dataloader.dataset.dataset.data_root', 'test_evaluator.ann_file']
    with pytest.raises(ValueError, match='names no data_root'):
        _tool_utils().set_data_root(Config(dict(test_evaluator=dict(type='M'))), '/new')
    # the config's own root again (as the README's commands pass it): nothing to move
    same = Config(dict(data_root='data/nus/', test_dataloader=dict(dataset=dict(
        type='X', data_root='data/nus/'))))
    assert _tool_utils().set_data_root(same, 'data/nus') == []
    assert same.test_dataloader.dataset.data_root == 'data/nus/'


def test_amp_without_a_gpu_stops_with_our_message(monkeypatch):
    from tools import train

    monkeypatch.setattr(train, 'amp_device_available', lambda: False)
    with pytest.raises(ValueError, match=r'--amp: AmpOptimWrapper .* needs a CUDA device'):
        train.build_cfg(train.parse_args([str(BEVDET), '--amp']))
    # a config that trains with AmpOptimWrapper itself gets the same stop, naming the config
    with pytest.raises(ValueError, match='optim_wrapper.type=AmpOptimWrapper'):
        train.build_cfg(train.parse_args([
            str(REPO / 'configs' / 'detection' / 'gaussianlss_r50_256x704_official_nus.py')]))
    monkeypatch.setattr(train, 'amp_device_available', lambda: True)
    assert train.build_cfg(train.parse_args([str(BEVDET), '--amp'])).optim_wrapper.type == \
        'AmpOptimWrapper'


@pytest.mark.skipif(__import__('torch').cuda.is_available(), reason='needs a machine without CUDA')
def test_amp_command_line_without_a_gpu():
    proc = subprocess.run([sys.executable, str(REPO / 'tools' / 'train.py'), str(BEVDET),
                           '--amp'], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 2
    assert 'train.py: error: --amp: AmpOptimWrapper' in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_score_thr_needs_show_dir_and_a_fraction():
    from tools import test as test_tool

    with pytest.raises(SystemExit):
        test_tool.parse_args([str(BEVDET), 'x.pth', '--score-thr', '0.3'])
    with pytest.raises(SystemExit):
        test_tool.parse_args([str(BEVDET), 'x.pth', '--show-dir', 'd', '--score-thr', '2'])


@pytest.fixture(scope='module')
def bevdet_random_checkpoint(tmp_path_factory) -> Path:
    import torch

    tool_utils = _tool_utils()
    torch.manual_seed(0)
    model = tool_utils.build_model(tool_utils.load_config(BEVDET))
    path = tmp_path_factory.mktemp('ckpt') / 'bevdet_random.pth'
    torch.save(dict(state_dict=model.state_dict(), meta=dict()), path)
    return path


def _pictures(folder: Path) -> list[Path]:
    return sorted(folder.glob('*.png'))


@pytest.mark.slow  # ~40 s on 2 busy cores (runner set-up, numba JIT, devkit evaluation)
def test_test_tool_data_root_show_dir_detection(tiny_nuscenes_root, bevdet_random_checkpoint,
                                                tmp_path):
    """The quickstart config as shipped, pointed at the tiny set with --data-root only."""
    import cv2

    from tools import test as test_tool

    work, show = tmp_path / 'work', tmp_path / 'show'
    common = [str(BEVDET), str(bevdet_random_checkpoint), '--data-root',
              str(tiny_nuscenes_root), '--cfg-options', *NO_WORKERS]
    # a random detector scores its boxes near 0.5: 0.0 draws them all, 0.99 none
    test_tool.main([*common[:2], '--work-dir', str(work), '--show-dir', str(show),
                    '--score-thr', '0.0', *common[2:]])
    assert (work / 'results' / 'pred_instances_3d' / 'results_nusc.json').is_file()
    with open(tiny_nuscenes_root / 'nuscenes_infos_val.pkl', 'rb') as f:
        infos = pickle.load(f)['data_list']
    pics = _pictures(show)
    # one picture per val sample, <sample_idx>_<token>.png
    assert sorted(p.stem.split('_', 1)[1] for p in pics) == sorted(i['token'][:12] for i in infos)
    all_boxes = cv2.imread(str(pics[0]))

    show_hi = tmp_path / 'show_hi'
    test_tool.main([*common[:2], '--work-dir', str(tmp_path / 'work_hi'), '--show-dir',
                    str(show_hi), '--score-thr', '0.99', *common[2:]])
    no_boxes = cv2.imread(str(_pictures(show_hi)[0]))
    assert all_boxes.shape == no_boxes.shape

    def greens(pic):  # the boxes' colour (anti-aliased); the synthetic grass is darker
        b, g, r = (pic[..., i].astype(int) for i in range(3))
        return int(((g > 200) & (b < 100) & (r < 100)).sum())

    assert greens(all_boxes) > greens(no_boxes) + 100


def test_test_tool_show_dir_segmentation(tiny_cfg, random_checkpoint, tmp_path):
    import cv2

    from tools import test as test_tool

    show = tmp_path / 'show'
    metrics = test_tool.main([str(tiny_cfg), str(random_checkpoint), '--work-dir',
                              str(tmp_path / 'work'), '--show-dir', str(show)])
    assert 'vehicle/iou_max' in metrics
    pics = _pictures(show)
    assert len(pics) == 1  # the tiny config's one val sample
    pic = cv2.imread(str(pics[0]))
    assert pic is not None and pic.shape[0] > 100 and pic.shape[1] > pic.shape[0]
