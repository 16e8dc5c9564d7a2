# GaussianLSS, pedestrian BEV segmentation (the official data=nuscenes_ped setting), 224x480.
_base_ = './gaussianlss_effb4_224x480_vehicle.py'
model = dict(bev_head=dict(groups=('pedestrian', )))
val_evaluator = dict(classes=['pedestrian'])
test_evaluator = val_evaluator
default_hooks = dict(checkpoint=dict(save_best='pedestrian/iou_max'))
