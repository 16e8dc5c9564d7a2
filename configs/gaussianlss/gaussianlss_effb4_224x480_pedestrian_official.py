# Paper Table 2, GaussianLSS, pedestrian, 224x480, visibility filtering: 18.0 IoU, as the
# authors' code trains it (HCIS-Lab/GaussianLSS README: `+experiment=GaussianLSS
# data=nuscenes_ped`): gaussianlss_effb4_224x480_vehicle_official.py (one 200 x 200 render,
# their OneCycle schedule of 360,000 steps, their gradient and initialisation) with the
# pedestrian group (their `ped`, `ped_center`, `ped_offset` towers) and visibility filtering
# (nuScenes token >= 2, their `min_visibility: 2`) in the losses and the metric. Their
# checkpoints of this run convert onto it (tools/model_converters/convert_official_checkpoint.py
# picks it for a checkpoint with `ped` towers). docs/reproduction.md.
_base_ = './gaussianlss_effb4_224x480_vehicle_official.py'
model = dict(bev_head=dict(groups=('pedestrian', ), min_visibility=2))
val_evaluator = dict(classes=['pedestrian'], min_visibility=2)
test_evaluator = val_evaluator
default_hooks = dict(checkpoint=dict(save_best='pedestrian/iou_max'))
