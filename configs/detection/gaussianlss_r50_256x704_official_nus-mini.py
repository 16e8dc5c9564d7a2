# gaussianlss_r50_256x704_official_nus.py (the authors' detector) on nuScenes v1.0-mini:
# trained on mini_train, evaluated on mini_val (NuScenesMetric takes the split from the info
# files' version). fp16 AMP as the full config (a GPU); on CPU use the _cpu variant. Infos:
#   python tools/dataset_converters/create_data.py nuscenes --root-path data/nuscenes \
#       --version v1.0-mini --extra-tag nuscenes-mini
_base_ = './gaussianlss_r50_256x704_official_nus.py'
# the lines of _base_/datasets/nuscenes_det_mini.py, which cannot be a second base here
# (the full config already sets these keys, and mmengine refuses keys that two bases
# both set); the metainfo version: the dataset stops on infos of another version
_mini = dict(version='v1.0-mini')
train_dataloader = dict(dataset=dict(ann_file='nuscenes-mini_infos_train.pkl', metainfo=_mini))
val_dataloader = dict(dataset=dict(ann_file='nuscenes-mini_infos_val.pkl', metainfo=_mini))
test_dataloader = val_dataloader
val_evaluator = dict(ann_file=_base_.data_root + 'nuscenes-mini_infos_val.pkl')
test_evaluator = val_evaluator
