# CPU-sized BEVDet-style GaussianLSS detector on the synthetic nuScenes
# (tools/dataset_converters/create_synthetic_nuscenes.py + tools/dataset_converters/create_data.py,
# v1.0-mini format: trained on mini_train, evaluated on mini_val with mmdet3d's NuScenesMetric).
# Small everything: a RegNetX-200MF backbone (timm 'regnetx_002', random init), 96x256 images,
# 32 channels, BEV +-51.2 m at 1.6 m (64 x 64, the devkit's 50 m evaluation range), a two-stage
# SECOND encoder and a thin CenterHead, trained with LiDAR depth supervision. The LSS baseline
# at this size:
# --cfg-options model.view_transform.type=LSSBaselineTransform
_base_ = [
    '../_base_/datasets/nuscenes_det.py', '../_base_/models/gaussianlss_bevdet_r50.py',
    '../_base_/schedules/adamw_cosine_24e_det.py', '../_base_/cpu_runtime.py'
]
data_root = 'data/nuscenes_synthetic/'
image_size = (96, 256)
bev_grid = 64
voxel_size = [1.6, 1.6, 8.0]
channels = 32

# the base pipelines at 96x256; in training fit the width (any source size: the tiny preset's
# 400x225 or 1600x900), keep the bottom rows, small rotations, the base's image flips.
# No BEV flips (the base's rotation and scale stay): a detector this small reads headings
# from the scene (which side of the road a vehicle drives on), and a mirrored BEV reverses
# that cue, so with BEV flips it heads half of the vehicles backwards (memorising its own
# frames: car orientation error 1.74 rad with them, 0.29 without;
# docs/benchmarks/detection_quickstart.md).
#
# LiDAR depth supervision (BEVDepth's; the model stays camera-only, the points are read in
# training only): a random-init backbone learning from 160 frames does not learn depth from
# the box losses alone: it fires along the roads where cars usually are instead (held-out car
# AP@2m 0.02 without it, 0.31 with it; docs/benchmarks/detection_quickstart.md). Off:
# --cfg-options model.depth_loss=None (the target is then computed and not used).
train_pipeline = [
    dict(type='LoadPointsFromFile', coord_type='LIDAR', load_dim=5, use_dim=3),
    *[dict(s, final_size=image_size, resize_lim=None, bot_pct_lim=(0.0, 0.05),
           rot_lim=(-3.0, 3.0)) if s.type == 'GaussianLSSImageAug' else
      dict(s, flip_x_prob=0.0, flip_y_prob=0.0) if s.type == 'GaussianLSSBEVAug'
      else s for s in _base_.train_pipeline[:4]],  # images, boxes, image and BEV augmentation
    dict(type='GaussianLSSLidarDepth', feature_stride=8),  # the neck's stride
    *_base_.train_pipeline[4:]]
test_pipeline = [dict(s, final_size=image_size) if s.type == 'GaussianLSSImageAug' else s
                 for s in _base_.test_pipeline]
# the dataset resolves the LiDAR file only with use_lidar
train_dataloader = dict(batch_size=2, num_workers=1,
                        dataset=dict(data_root=data_root, pipeline=train_pipeline,
                                     modality=dict(use_camera=True, use_lidar=True)))
val_dataloader = dict(batch_size=4, num_workers=1,
                      dataset=dict(data_root=data_root, pipeline=test_pipeline))
test_dataloader = val_dataloader
val_evaluator = dict(data_root=data_root, ann_file=data_root + 'nuscenes_infos_val.pkl')
test_evaluator = val_evaluator

model = dict(
    depth_loss=dict(type='GaussianLSSDepthLoss', loss_weight=3.0),
    img_backbone=dict(_delete_=True, type='GaussianLSSTimmBackbone', model_name='regnetx_002',
                      out_indices=(2, 3), pretrained=False),  # random init: nothing to fetch
    img_neck=dict(in_channels=[56, 152], out_channels=channels, num_convs=2),
    view_transform=dict(
        in_channels=channels, out_channels=channels, image_size=image_size,
        depth_range=(1.0, 61.0), num_depth_bins=32, mid_channels=channels, num_res_blocks=1,
        bev_scales=(16, 32, bev_grid)),
    bev_backbone=dict(in_channels=channels, out_channels=[32, 64], layer_nums=[1, 1],
                      layer_strides=[1, 2]),
    bev_neck=dict(in_channels=[32, 64], out_channels=[32, 32], upsample_strides=[1, 2]),
    bbox_head=dict(
        in_channels=64, share_conv_channel=32,
        bbox_coder=dict(voxel_size=voxel_size[:2]),
        separate_head=dict(type='SeparateHead', init_bias=-2.19, final_kernel=3, head_conv=32)),
    train_cfg=dict(grid_size=[bev_grid, bev_grid, 1], voxel_size=voxel_size, min_radius=1),
    test_cfg=dict(voxel_size=voxel_size[:2]))

# 40 epochs = 3,200 iterations at batch 2 on mini_train's 160 frames, what
# tools/detection_quickstart.py trains the three detectors for (about 24 min idle on 2 cores)
max_epochs = 40
# 5e-3: with depth supervision 2e-3 underfits in 40 epochs (held-out car AP@2m 0.31 at 2e-3,
# 0.34 at 5e-3; NDS 0.086, 0.106)
lr = 5e-3
optim_wrapper = dict(optimizer=dict(lr=lr, weight_decay=1e-4),
                     paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=1.0)}))
param_scheduler = [
    dict(type='LinearLR', start_factor=0.1, by_epoch=False, begin=0, end=40),
    dict(type='CosineAnnealingLR', T_max=max_epochs, eta_min=lr * 2e-2, by_epoch=True,
         begin=0, end=max_epochs, convert_to_iter_based=True),
]
# the query-head quickstarts (bevformer_, official_quickstart_cpu.py) keep 2e-3, which their
# learning tests are calibrated for: optim_wrapper lr and this schedule
query_head_lr = 2e-3
query_head_schedule = [
    dict(type='LinearLR', start_factor=0.1, by_epoch=False, begin=0, end=40),
    dict(type='CosineAnnealingLR', T_max=max_epochs, eta_min=query_head_lr * 2e-2, by_epoch=True,
         begin=0, end=max_epochs, convert_to_iter_based=True),
]
train_cfg = dict(max_epochs=max_epochs, val_interval=max_epochs)
default_hooks = dict(checkpoint=dict(interval=max_epochs))
