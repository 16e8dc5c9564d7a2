# gaussianlss_r50_256x704_bevformer_nus.py on nuScenes v1.0-mini: trained on mini_train,
# evaluated on mini_val (NuScenesMetric takes the split from the info files' version). Infos:
#   python tools/dataset_converters/create_data.py nuscenes --root-path data/nuscenes \
#       --version v1.0-mini --extra-tag nuscenes-mini
# The full config's bases, with the v1.0-mini dataset (nuscenes_det_mini.py) in place of
# nuscenes_det.py.
_base_ = [
    '../_base_/datasets/nuscenes_det_mini.py', '../_base_/models/gaussianlss_bevformer_r50.py',
    '../_base_/schedules/adamw_cosine_24e_det.py', '../_base_/det_runtime.py'
]
