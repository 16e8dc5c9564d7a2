# gaussianlss_r50_256x704_bevdet_nus.py on nuScenes v1.0-mini: trained on mini_train,
# evaluated on mini_val (NuScenesMetric takes the split from the info files' version). Infos:
#   python tools/create_data.py nuscenes --root-path data/nuscenes --version v1.0-mini \
#       --extra-tag nuscenes-mini
_base_ = './gaussianlss_r50_256x704_bevdet_nus.py'
# metainfo version: the dataset stops on infos made from another nuScenes version
_mini = dict(version='v1.0-mini')
train_dataloader = dict(dataset=dict(ann_file='nuscenes-mini_infos_train.pkl', metainfo=_mini))
val_dataloader = dict(dataset=dict(ann_file='nuscenes-mini_infos_val.pkl', metainfo=_mini))
test_dataloader = val_dataloader
val_evaluator = dict(ann_file=_base_.data_root + 'nuscenes-mini_infos_val.pkl')
test_evaluator = val_evaluator
