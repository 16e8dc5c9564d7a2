# The BEVDet quickstart detector with class-balanced grouping and sampling (CBGS, as BEVDet
# trains on nuScenes): GaussianLSSCBGSDataset repeats the training frames of each class until
# every class holds the same share of an epoch (mini_train of the default synthetic world:
# 160 frames -> 910 samples an epoch, so 7 epochs are the 3,200 iterations of the quickstart's
# 40). Held out, at equal iterations, it did not change NDS (0.109 against 0.106;
# docs/benchmarks/detection_quickstart.md):
# python tools/detection_quickstart.py --detectors bevdet --epochs 7 \
#     --config configs/quickstart/bevdet_cbgs_quickstart_cpu.py
_base_ = ['./bevdet_quickstart_cpu.py']
train_dataloader = dict(dataset=dict(_delete_=True, type='GaussianLSSCBGSDataset',
                                     dataset=_base_.train_dataloader.dataset))
