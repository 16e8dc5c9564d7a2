# GaussianLSS with EfficientNet-B4 (paper; modules as the authors' code, docs/reproduction.md):
# backbone blocks 0-21 (strides 8/16, 56 + 160 channels) -> upsample + concat (216 channels at
# stride 8, no neck convs) -> GaussianLSSTransform (three branches: 3x3 216->256 + BN + ReLU,
# 2 bottlenecks, 1x1; depth 1-61 m, 64 bins, k = 0.5, BEV 50/100/200 fused) -> U-Net (one
# bottleneck per level) -> vehicle segmentation, centerness (L2, x2), offset (L1, x0.1) heads.
# Backbone as the authors' (efficientnet_pytorch B4, timm's tf_efficientnet_b4 block for block):
# their ImageNet AutoAugment weights, timm's tf_efficientnet_b4.aa_in1k (a port of the same
# TensorFlow checkpoint), selected by the tag in model_name: without it timm 1.0 would load its
# default tag for tf_efficientnet_b4, the Noisy-Student ns_jft_in1k weights. Loaded when
# training starts, from timm's Hugging Face cache or a download; offline, give
# model.img_backbone.checkpoint=PATH, or pretrained=False to train from random weights.
# BN momentum 0.01, drop-connect 0.2 x idx / 22 (timm spreads drop_path_rate over all 32
# blocks), "same" padding fixed as for a 380 x 380 input.
model = dict(
    type='GaussianLSSSegmentor',
    data_preprocessor=dict(
        type='Det3DDataPreprocessor',
        mean=[123.675, 116.28, 103.53], std=[58.395, 57.12, 57.375], bgr_to_rgb=True),
    img_backbone=dict(type='GaussianLSSTimmBackbone', model_name='tf_efficientnet_b4.aa_in1k',
                      out_indices=(2, 3), pretrained=True, checkpoint=None, bn_momentum=0.01,
                      drop_path_rate=0.2 * 32 / 22, same_padding_input_size=380),
    img_neck=dict(type='AlignConcatNeck', in_channels=[56, 160], out_channels=216,
                  in_indices=(0, 1), num_convs=0),
    view_transform=dict(
        type='GaussianLSSTransform', in_channels=216, out_channels=128, image_size=(224, 480),
        depth_range=(1.0, 61.0), num_depth_bins=64, error_tolerance=0.5,
        opacity_threshold=0.01, bev_range=(-50.0, -50.0, 50.0, 50.0),
        bev_scales=(50, 100, 200), mid_channels=256, num_res_blocks=2,
        branch_conv_bias=(False, True, True)),
    bev_decoder=dict(type='GaussianLSSUNetDecoder', in_channels=128, channels=(128, 128, 256),
                     out_channels=128, num_blocks=1),
    bev_head=dict(
        type='GaussianLSSBEVSegHead', in_channels=128, groups=('vehicle', ),
        with_seg=True, with_center=True, with_offset=True, min_visibility=0,
        offset_region='all', seg_prior=None,  # the authors' loss region and default init
        loss_seg=dict(type='GaussianLSSFocalLoss', alpha=-1.0, gamma=2.0, loss_weight=1.0),
        loss_center=dict(type='GaussianLSSCenternessLoss', loss_weight=2.0),
        loss_offset=dict(type='GaussianLSSOffsetLoss', loss_weight=0.1)))
