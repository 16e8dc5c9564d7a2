# Detection schedule of the GaussianLSS paper (BEVDet's): AdamW lr 2e-4, weight decay 0.01,
# image backbone lr x0.1, gradient clip 35, 500-iteration linear warm-up, then cosine decay
# over 24 epochs; batch 8 in total (the dataset config's 4 per GPU x 2 GPUs; with another
# total, `tools/train.py --auto-scale-lr` scales lr linearly).
max_epochs = 24
lr = 2e-4

optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='AdamW', lr=lr, weight_decay=0.01),
    paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1)}),
    clip_grad=dict(max_norm=35, norm_type=2))

param_scheduler = [
    dict(type='LinearLR', start_factor=1e-3, by_epoch=False, begin=0, end=500),
    dict(type='CosineAnnealingLR', T_max=max_epochs, eta_min=lr * 1e-3, by_epoch=True,
         begin=0, end=max_epochs, convert_to_iter_based=True),
]

# mmengine's EpochBasedTrainLoop that resumes a mid-epoch checkpoint at its batch
train_cfg = dict(type='GaussianLSSEpochBasedTrainLoop', max_epochs=max_epochs, val_interval=max_epochs)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')

auto_scale_lr = dict(enable=False, base_batch_size=8)
