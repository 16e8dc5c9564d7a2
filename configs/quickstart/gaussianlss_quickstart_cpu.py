# CPU-sized GaussianLSS on the synthetic nuScenes
# (tools/dataset_converters/create_synthetic_nuscenes.py): what `tools/quickstart.py` trains.
# Small everything: a RegNetX-200MF backbone (timm 'regnetx_002', random init), 96x256 images,
# 32 feature channels, BEV +-24 m at 0.5 m (96 x 96), one bottleneck per U-Net level,
# 16-channel head towers. Vehicle segmentation, centerness and offset.
_base_ = [
    '../_base_/datasets/nuscenes_bev_vehicle.py', '../_base_/models/gaussianlss_effb4.py',
    '../_base_/schedules/adamw_cosine_50e.py', '../_base_/cpu_runtime.py'
]
data_root = 'data/nuscenes_synthetic/'
camera_order = {{_base_.camera_order}}
image_size = (96, 256)
bev_range = (-24.0, -24.0, 24.0, 24.0)
bev_resolution = 0.5
channels = 32

train_pipeline = [
    dict(type='LoadGaussianLSSMultiViewImages', camera_order=camera_order),
    dict(type='LoadGaussianLSSAnnotations3D'),
    # fit the width, keep the bottom 96 rows (the sky carries nothing)
    dict(type='GaussianLSSImageAug', final_size=image_size, bot_pct_lim=(0.0, 0.05),
         rot_lim=(-3.0, 3.0)),
    # +-10 deg BEV rotation (not the paper's 22.5): the short run underfits, not overfits
    dict(type='GaussianLSSBEVAug', rot_range=(-0.1745, 0.1745), flip_x_prob=0.5,
         flip_y_prob=0.5),
    dict(type='GaussianLSSBEVTargets', bev_range=bev_range, resolution=bev_resolution),
    dict(type='PackGaussianLSSInputs', keys=['img']),
]
test_pipeline = [
    dict(type='LoadGaussianLSSMultiViewImages', camera_order=camera_order),
    dict(type='LoadGaussianLSSAnnotations3D'),
    dict(type='GaussianLSSImageAug', final_size=image_size, test_mode=True),
    dict(type='GaussianLSSBEVAug', test_mode=True),
    dict(type='GaussianLSSBEVTargets', bev_range=bev_range, resolution=bev_resolution),
    dict(type='PackGaussianLSSInputs', keys=['img']),
]
# batch 2: twice the optimiser steps per epoch for the same compute (the CPU budget is
# steps-bound, not throughput-bound)
train_dataloader = dict(batch_size=2, num_workers=1,
                        dataset=dict(data_root=data_root, pipeline=train_pipeline))
val_dataloader = dict(batch_size=4, num_workers=1,
                      dataset=dict(data_root=data_root, pipeline=test_pipeline))
test_dataloader = val_dataloader

model = dict(
    img_backbone=dict(_delete_=True, type='GaussianLSSTimmBackbone', model_name='regnetx_002',
                      out_indices=(2, 3), pretrained=False),  # random init: nothing to fetch
    img_neck=dict(in_channels=[56, 152], out_channels=channels, num_convs=2),
    view_transform=dict(
        in_channels=channels, out_channels=channels, image_size=image_size,
        depth_range=(1.0, 35.0), num_depth_bins=32, mid_channels=channels, num_res_blocks=1,
        bev_range=bev_range, bev_scales=(24, 48, 96)),
    bev_decoder=dict(in_channels=channels, channels=(channels, channels, 2 * channels),
                     out_channels=channels, num_blocks=1, stem_kernel=5),
    # Plain positive-weighted BCE (gamma 0, positives x 3) instead of the paper's focal loss:
    # with a few hundred steps from random init, focal loss leaves every probability under the
    # 0.40-0.50 IoU thresholds. A 5 % prior (about the vehicle share of the 48 m grid) starts
    # the logits near the optimum; the offset loss (pixels, ~20x the others) is scaled down so
    # it does not dominate the shared decoder's gradients.
    bev_head=dict(in_channels=channels, head_channels=16, seg_prior=0.05,
                  loss_seg=dict(type='GaussianLSSFocalLoss', alpha=0.75, gamma=0.0,
                                loss_weight=1.0),
                  loss_offset=dict(type='GaussianLSSOffsetLoss', loss_weight=0.02)))

max_epochs = 16
lr = 3e-3
optim_wrapper = dict(optimizer=dict(lr=lr, weight_decay=1e-4))
param_scheduler = [
    dict(type='LinearLR', start_factor=0.1, by_epoch=False, begin=0, end=40),
    dict(type='CosineAnnealingLR', T_max=max_epochs, eta_min=lr * 2e-2, by_epoch=True,
         begin=0, end=max_epochs, convert_to_iter_based=True),
]
train_cfg = dict(max_epochs=max_epochs, val_interval=max_epochs)
default_hooks = dict(checkpoint=dict(interval=max_epochs))
