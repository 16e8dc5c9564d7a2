# The schedule of the authors' segmentation runs (their Lightning config): AdamW, weight decay
# 1e-7, gradient clip 5, OneCycle over 360,000 optimizer steps (start 1e-4 = 3e-4 / 3, 5 %
# linear warm-up to 3e-4, linear decay to 5e-6 = 1e-4 / 20). At a total batch of 8 (4 per
# GPU x 2) that is about 102 nuScenes epochs. Validation and a checkpoint every 3,517
# iterations (one epoch at batch 8); the best checkpoint is kept by the leaf config.
max_iters = 360000
lr = 3e-4
val_interval = 3517

optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='AdamW', lr=lr, weight_decay=1e-7),
    clip_grad=dict(max_norm=5.0, norm_type=2))

param_scheduler = [
    dict(type='OneCycleLR', eta_max=lr, total_steps=max_iters, pct_start=0.05, div_factor=3.0,
         final_div_factor=20.0, anneal_strategy='linear', by_epoch=False, begin=0,
         end=max_iters),
]

train_cfg = dict(type='IterBasedTrainLoop', max_iters=max_iters, val_interval=val_interval)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')

auto_scale_lr = dict(enable=False, base_batch_size=8)
