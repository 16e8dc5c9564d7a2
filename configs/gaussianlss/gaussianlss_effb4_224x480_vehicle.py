# GaussianLSS, vehicle BEV segmentation, EfficientNet-B4, 224x480, no visibility filtering
# (paper Table 1). 50 epochs, AdamW 3e-4, wd 1e-7, cosine, batch 8 (4 per GPU x 2).
_base_ = [
    '../_base_/datasets/nuscenes_bev_vehicle.py', '../_base_/models/gaussianlss_effb4.py',
    '../_base_/schedules/adamw_cosine_50e.py', '../_base_/default_runtime.py'
]
default_hooks = dict(checkpoint=dict(save_best='vehicle/iou_max', rule='greater'))
