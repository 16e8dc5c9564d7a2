# The GaussianLSS authors' 3D detector as released (HCIS-Lab/GaussianLSS-3D-Detection,
# configs/r50_nuimg_704x256.py, whose header reports NDS 35.6 / mAP 28.3 on nuScenes val;
# the paper's detection table, "3D Detection Performance on nuScenes Validation", gives
# GaussianLSS NDS 34.0 / mAP 26.6), rebuilt from our modules. nuScenes v1.0-trainval,
# evaluated on 'val' with mmdet3d's NuScenesMetric.
#   ResNet-50 (C4 + C5) -> mmdet FPN (256 ch, strides 16 / 32) -> AlignConcatNeck (stride 32
#   upsampled x2 and concatenated: 512 ch at stride 16) -> GaussianLSSTransform with their
#   detection lifting (one 3x3 conv with bias + 1x1 per branch, ray and position embeddings,
#   one 200 x 200 render over +-50 m, Conv7x7 + Conv3x3 after it: 256 ch) ->
#   GaussianLSSSparseQueryHead (900 grid-initialised box queries, one shared SparseBEV-style
#   layer applied 6 times, 10 denoising groups, code weights (2, 2, 1, ...) in loss and cost).
# Training as theirs: AdamW lr 2e-4, wd 0.01, image backbone and deformable sampling offsets
# lr x0.1, 500-iteration linear warm-up from 1/3, cosine (stepped per epoch, as mmcv's
# CosineAnnealing hook in their epoch runner) to 1e-3 x lr over 24 epochs, gradient clip 35,
# batch 8 in total (4 per GPU x 2 GPUs here), fp16 mixed precision with a static loss scale
# of 512 (mmengine AmpOptimWrapper: CUDA only; mmengine's plain OptimWrapper takes no
# loss_scale, so `--cfg-options optim_wrapper.type=OptimWrapper` alone fails: on CPU use
# gaussianlss_r50_256x704_official_nus-mini_cpu.py, the same model and schedule in fp32).
# Needs the nuImages weights: the backbone loads mmdet3d's nuImages Cascade Mask R-CNN R50
# (their load_from) when training starts: downloaded into torch's hub cache when online, or
# `--cfg-options model.img_backbone.init_cfg.checkpoint=PATH`.
# What differs from their code: docs/reproduction.md (the detection rows).
_base_ = [
    '../_base_/datasets/nuscenes_det.py', '../_base_/models/gaussianlss_bevdet_r50.py',
    '../_base_/models/sparse_query_head.py', '../_base_/det_runtime.py'
]
# theirs: point_cloud_range (-50, -50, -5, 50, 50, 3); the BEV, the queries' range and the
# ground-truth filter all cover +-50 m
point_cloud_range = [-50.0, -50.0, -5.0, 50.0, 50.0, 3.0]
bev_range = (-50.0, -50.0, 50.0, 50.0)
image_size = (256, 704)
embed_dims = 256
fpn_channels = 256

model = dict(
    _delete_=True,
    type='GaussianLSSBEVFormerDet',
    # theirs: GridMask(ratio=0.5, prob=0.7) on the normalised training images in the model
    data_preprocessor=dict(
        type='Det3DDataPreprocessor',
        mean=[123.675, 116.28, 103.53], std=[58.395, 57.12, 57.375], bgr_to_rgb=True,
        batch_augments=[dict(type='GaussianLSSGridMask', ratio=0.5, prob=0.7)]),
    # theirs: 4 stages, out_indices (2, 3) = C4 (1024 ch, stride 16) and C5 (2048, stride 32)
    img_backbone=dict(
        type='mmdet.ResNet', depth=50, num_stages=4, out_indices=(2, 3), frozen_stages=1,
        norm_cfg=dict(type='BN', requires_grad=True), norm_eval=True, style='pytorch',
        with_cp=False, init_cfg=_base_.nuimages_r50_init),
    # run in sequence (CameraBEVBase): FPN (theirs: 2 levels to 256 ch), then their encoder's
    # AlignRes(scale_factors=[1, 2]) + concatenation: 512 ch at stride 16, no convolutions
    img_neck=[
        dict(type='mmdet.FPN', in_channels=[1024, 2048], out_channels=fpn_channels,
             num_outs=2),
        dict(type='AlignConcatNeck', in_channels=[fpn_channels, fpn_channels],
             out_channels=2 * fpn_channels, in_indices=(0, 1), num_convs=0),
    ],
    # their GaussianLSSTransformerEncoder: depth 1-61 m in 64 bins, one Conv3x3 (bias) + BN +
    # ReLU + 1x1 per branch, ray / position embeddings added to the Gaussians' features, one
    # 200 x 200 render (0.5 m), Conv7x7 + Conv3x3 after it (docs/reproduction.md); their
    # rasterizer's gradient on the means (x 0.5 W / 0.5 H = 100, their backward.cu); PyTorch's
    # default initialisation of the convs, as their plain nn.Conv2d layers
    view_transform=dict(
        type='GaussianLSSTransform', in_channels=2 * fpn_channels, out_channels=embed_dims,
        image_size=image_size, depth_range=(1.0, 61.0), num_depth_bins=64,
        error_tolerance=0.5, opacity_threshold=0.01, bev_range=bev_range, bev_scales=(200,),
        mid_channels=256, mean_grad='authors', conv_init='pytorch',
        **_base_.detection_lifting),
    bbox_head=dict(_base_.sparse_query_head, in_channels=embed_dims,
                   point_cloud_range=point_cloud_range),
    # None: the head keeps its own matching cost (focal x2 + code-weighted L1 x0.25 over all
    # ten entries, theirs); a train_cfg here would replace the head's assigner
    train_cfg=None,
    test_cfg=dict(max_num=300, score_threshold=0.05))

# -- data: their SparseBEV-style augmentation -----------------------------------------------
train_pipeline = [
    dict(type='LoadGaussianLSSMultiViewImages', camera_order=_base_.camera_order),
    dict(type='LoadGaussianLSSAnnotations3D'),
    # theirs: ObjectRangeFilter / ObjectNameFilter on the un-augmented boxes, +-50 m
    dict(type='ObjectRangeFilter', point_cloud_range=point_cloud_range),
    dict(type='ObjectNameFilter', classes=_base_.class_names),
    # their RandomTransformImage: one draw per sample for all six views: scale 0.38-0.55,
    # random crop keeping the bottom rows, horizontal flip (p 0.5), no rotation
    dict(type='GaussianLSSImageAug', final_size=image_size, resize_lim=(0.38, 0.55),
         bot_pct_lim=(0.0, 0.0), rot_lim=(0.0, 0.0), rand_flip=True,
         shared_across_views=True),
    # their GpuPhotoMetricDistortion (in the model, on GPU, per image) as a pipeline stage:
    # mmdet PhotoMetricDistortion on each view, drawn per view, same values
    dict(type='GaussianLSSMultiViewPhotoMetric'),
    # their GlobalRotScaleTransImage: rotation +-0.3925 rad, scale 0.95-1.05, no flips
    dict(type='GaussianLSSBEVAug', rot_range=(-0.3925, 0.3925),
         scale_ratio_range=(0.95, 1.05), flip_x_prob=0.0, flip_y_prob=0.0),
    dict(type='PackGaussianLSSInputs', keys=['img', 'gt_bboxes_3d', 'gt_labels_3d']),
]
# their use_valid_flag=True (boxes without LiDAR/radar points dropped) = keep_empty_boxes=False
# of nuscenes_det.py; the test pipeline is nuscenes_det.py's (their test view: scale 0.44,
# bottom 256 rows, centred crop)
train_dataloader = dict(batch_size=4, dataset=dict(pipeline=train_pipeline))

# -- schedule ---------------------------------------------------------------------------------
max_epochs = 24
lr = 2e-4
optim_wrapper = dict(
    type='AmpOptimWrapper', dtype='float16', loss_scale=512.0,
    optimizer=dict(type='AdamW', lr=lr, weight_decay=0.01),
    # 'sampling_offsets': mmcv MultiScaleDeformableAttention's offset layer in the head
    # (bbox_head.layer.cross_attn.sampling_offsets), theirs 'sampling_offset'
    paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1),
                                    'sampling_offsets': dict(lr_mult=0.1)}),
    clip_grad=dict(max_norm=35, norm_type=2))
param_scheduler = [
    dict(type='LinearLR', start_factor=1.0 / 3, by_epoch=False, begin=0, end=500),
    dict(type='CosineAnnealingLR', T_max=max_epochs, eta_min=lr * 1e-3, by_epoch=True,
         begin=0, end=max_epochs),
]
train_cfg = dict(type='GaussianLSSEpochBasedTrainLoop', max_epochs=max_epochs, val_interval=1)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')
auto_scale_lr = dict(enable=False, base_batch_size=8)

# theirs: a checkpoint and an evaluation every epoch, the last one kept (and the best NDS:
# det_runtime.py)
default_hooks = dict(checkpoint=dict(interval=1, max_keep_ckpts=1))
