# GaussianLSS, pedestrian BEV segmentation, 224x480 (paper Table 2, GaussianLSS row, which is
# evaluated with visibility filtering): objects less than 40 % visible (nuScenes visibility
# token < 2) are ignored by the losses and the metric, as the authors' min_visibility: 2.
_base_ = './gaussianlss_effb4_224x480_vehicle.py'
model = dict(bev_head=dict(groups=('pedestrian', ), min_visibility=2))
val_evaluator = dict(classes=['pedestrian'], min_visibility=2)
test_evaluator = val_evaluator
default_hooks = dict(checkpoint=dict(save_best='pedestrian/iou_max'))
