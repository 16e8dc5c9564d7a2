# The CPU quickstart (gaussianlss_quickstart_cpu.py) for map segmentation: drivable area,
# pedestrian crossing, walkway and divider from the synthetic set's map expansion, one
# channel each of a shared tower, plain BCE (a few hundred steps from random init, as the
# vehicle quickstart's loss). `python tools/quickstart.py --task map`.
_base_ = './gaussianlss_quickstart_cpu.py'
map_layers = ('drivable_area', 'ped_crossing', 'walkway', 'divider')
map_stage = dict(type='GaussianLSSMapLayers', data_root=_base_.data_root, layers=map_layers,
                 bev_range=_base_.bev_range, resolution=_base_.bev_resolution)
train_pipeline = [*_base_.train_pipeline[:-1], map_stage, _base_.train_pipeline[-1]]
test_pipeline = [*_base_.test_pipeline[:-1], map_stage, _base_.test_pipeline[-1]]
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
val_dataloader = dict(dataset=dict(pipeline=test_pipeline))
test_dataloader = val_dataloader
model = dict(bev_head=dict(
    groups=(), map_layers=map_layers,
    loss_map=dict(type='GaussianLSSFocalLoss', alpha=-1.0, gamma=0.0, loss_weight=1.0)))
val_evaluator = dict(classes=list(map_layers))
test_evaluator = val_evaluator
