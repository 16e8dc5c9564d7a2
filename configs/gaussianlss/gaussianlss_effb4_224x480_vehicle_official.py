# Paper Table 1, GaussianLSS (EN-b4), vehicle, 224x480, no visibility filtering: 38.3 IoU, as
# the authors' code trains it (the paper's numbers come from that code).
# The authors' code for the vehicle model (HCIS-Lab/GaussianLSS): the model of
# gaussianlss_effb4_224x480_vehicle.py rendered once on the 200 x 200 grid (no 50/100 scales,
# no fusion layer; 8,319,957 trainable parameters, as their modules) and their OneCycle
# schedule of 360,000 steps. What differs from the paper-default config and why:
# docs/reproduction.md.
_base_ = [
    '../_base_/datasets/nuscenes_bev_vehicle.py', '../_base_/models/gaussianlss_effb4.py',
    '../_base_/schedules/adamw_onecycle_360k_official.py', '../_base_/default_runtime.py'
]
# one render; their gradient on the Gaussian means (their CUDA backward's 0.5 W / 0.5 H
# screen-space factor, x 100 on the 200 x 200 grid; docs/reproduction.md); the decoder in their
# BEV row order (front first), so that their checkpoints convert exactly
# (tools/model_converters/convert_official_checkpoint.py); PyTorch's default initialisation of
# every conv of the branches, decoder and heads, as their plain torch layers (mmcv's ConvModule
# would start them with Kaiming fan-out, 2.25-2.45x the weight std)
model = dict(view_transform=dict(bev_scales=(200, ), mean_grad='authors', conv_init='pytorch'),
             bev_decoder=dict(flip_rows=True, conv_init='pytorch'),
             bev_head=dict(conv_init='pytorch'))
default_hooks = dict(
    checkpoint=dict(by_epoch=False, interval={{_base_.val_interval}}, max_keep_ckpts=3,
                    save_best='vehicle/iou_max', rule='greater'),
    iter_checkpoint=dict(interval=-1))  # off: the checkpoint hook above is the iteration one
log_processor = dict(by_epoch=False)
