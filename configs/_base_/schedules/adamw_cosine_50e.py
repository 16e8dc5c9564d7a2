# GaussianLSS paper schedule (Table 1): AdamW, lr 3e-4, weight decay 1e-7, cosine decay,
# 50 epochs; batch 8 in total (e.g. 8 GPUs x 1 or 2 x 4). A short linear warm-up first.
max_epochs = 50
lr = 3e-4

optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='AdamW', lr=lr, weight_decay=1e-7),
    clip_grad=dict(max_norm=5.0, norm_type=2))

param_scheduler = [
    dict(type='LinearLR', start_factor=0.01, by_epoch=False, begin=0, end=500),
    dict(type='CosineAnnealingLR', T_max=max_epochs, eta_min=lr * 1e-3, by_epoch=True,
         begin=0, end=max_epochs, convert_to_iter_based=True),
]

# mmengine's EpochBasedTrainLoop that resumes a mid-epoch checkpoint at its batch
train_cfg = dict(type='GaussianLSSEpochBasedTrainLoop', max_epochs=max_epochs, val_interval=5)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')

# total batch of the paper; `tools/train.py --auto-scale-lr` scales lr to other totals
auto_scale_lr = dict(enable=False, base_batch_size=8)
