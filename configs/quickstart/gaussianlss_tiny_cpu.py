# The quickstart model on the tiny synthetic set: a one-minute smoke run of the whole chain
# (data, training, validation, the tools) and the config of docs/tools.md's examples. Make the
# data first:
#   python tools/dataset_converters/create_synthetic_nuscenes.py \
#       --out-dir data/nuscenes_synthetic_tiny --preset tiny
#   python tools/dataset_converters/create_data.py nuscenes \
#       --root-path data/nuscenes_synthetic_tiny --version v1.0-mini
# 3 training and 3 validation keyframes, batch 1, no worker processes, 12 epochs (36 steps), and
# the retained-Gaussians hook. Nothing learnt here means anything: it shows that things run.
_base_ = ['./gaussianlss_quickstart_cpu.py']

data_root = 'data/nuscenes_synthetic_tiny/'
_loader = dict(batch_size=1, num_workers=0, persistent_workers=False)
train_dataloader = dict(**_loader, dataset=dict(data_root=data_root))
val_dataloader = dict(**_loader, dataset=dict(data_root=data_root))
test_dataloader = val_dataloader

max_epochs = 12
param_scheduler = [
    dict(type='LinearLR', start_factor=0.5, by_epoch=False, begin=0, end=3),
    dict(type='CosineAnnealingLR', T_max=max_epochs, by_epoch=True, begin=0, end=max_epochs,
         convert_to_iter_based=True),
]
train_cfg = dict(max_epochs=max_epochs, val_interval=max_epochs)
default_hooks = dict(logger=dict(interval=1), checkpoint=dict(interval=max_epochs))
custom_hooks = [dict(type='GaussianLSSRetainedGaussiansHook')]
log_processor = dict(window_size=1)
