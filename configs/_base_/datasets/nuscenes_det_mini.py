# nuscenes_det.py on nuScenes v1.0-mini: trained on mini_train, evaluated on mini_val
# (NuScenesMetric takes the split from the info files' version), from the same data root.
# Infos:
#   python tools/dataset_converters/create_data.py nuscenes --root-path data/nuscenes \
#       --version v1.0-mini --extra-tag nuscenes-mini
# The *_nus-mini detection configs list it in place of nuscenes_det.py. (A config that
# inherits a full *_nus.py leaf cannot list it beside that leaf: mmengine refuses keys that
# two bases both set; gaussianlss_r50_256x704_official_nus-mini.py repeats these lines.)
_base_ = './nuscenes_det.py'
# metainfo version: the dataset stops on infos made from another nuScenes version
_mini = dict(version='v1.0-mini')
train_dataloader = dict(dataset=dict(ann_file='nuscenes-mini_infos_train.pkl', metainfo=_mini))
val_dataloader = dict(dataset=dict(ann_file='nuscenes-mini_infos_val.pkl', metainfo=_mini))
test_dataloader = val_dataloader
val_evaluator = dict(ann_file=_base_.data_root + 'nuscenes-mini_infos_val.pkl')
test_evaluator = val_evaluator
