# The BEVDet quickstart detector with class-balanced grouping and sampling (CBGS, as BEVDet
# trains on nuScenes): GaussianLSSCBGSDataset repeats the training frames of each class until
# every class holds the same share of an epoch (mini_train of the default synthetic world:
# 160 frames -> 910 samples an epoch, so its 10 epochs are 4,550 iterations, about 35 min on
# 2 idle cores). Held out, over three worlds, NDS 0.101 on average against the plain
# config's 0.087 at 3,200 iterations (docs/benchmarks/detection_quickstart.md):
# python tools/detection_quickstart.py --detectors bevdet \
#     --config configs/quickstart/bevdet_cbgs_quickstart_cpu.py
_base_ = ['./bevdet_quickstart_cpu.py']
train_dataloader = dict(dataset=dict(_delete_=True, type='GaussianLSSCBGSDataset',
                                     dataset=_base_.train_dataloader.dataset))

max_epochs = 10
param_scheduler = [
    _base_.param_scheduler[0],
    dict(_base_.param_scheduler[1], T_max=max_epochs, end=max_epochs),
]
train_cfg = dict(max_epochs=max_epochs, val_interval=max_epochs)
default_hooks = dict(checkpoint=dict(interval=max_epochs))
