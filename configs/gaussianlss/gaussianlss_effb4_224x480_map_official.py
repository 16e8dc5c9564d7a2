# Paper: not in the paper (its map table has four classes, gaussianlss_effb4_224x480_map.py).
# The authors' code's map run (HCIS-Lab/GaussianLSS, `+experiment=GaussianLSS_map`):
# the official vehicle model (one 200 x 200 render, their OneCycle schedule of 360,000 steps,
# their pipeline) with its head replaced by seven map layers, lane, road_segment, road_divider,
# lane_divider, ped_crossing, walkway, carpark_area, each with its own tower and binary focal
# loss (weight 1), no visibility filtering. The layers are rasterised as the nuScenes devkit's
# NuScenesMap.get_map_mask that their code calls (fillPoly with rounded vertices, boundary
# included; lines of thickness 2 on truncated vertices; invalid polygons skipped outside
# drivable_area). An IoU per layer; the best checkpoint on their mean. docs/reproduction.md.
_base_ = './gaussianlss_effb4_224x480_vehicle_official.py'
map_layers = ('lane', 'road_segment', 'road_divider', 'lane_divider', 'ped_crossing', 'walkway',
              'carpark_area')
map_stage = dict(type='GaussianLSSMapLayers', data_root=_base_.data_root, layers=map_layers,
                 bev_range=_base_.bev_range, resolution=_base_.bev_resolution,
                 fill_rule='fillpoly', line_vertices='floor', line_width=2,
                 skip_invalid_polygons=True)
# the base (official vehicle) pipelines as they are, augmentation included, with the map stage
# before their last stage, the packing
train_pipeline = [*_base_.train_pipeline[:-1], map_stage, _base_.train_pipeline[-1]]
test_pipeline = [*_base_.test_pipeline[:-1], map_stage, _base_.test_pipeline[-1]]
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
val_dataloader = dict(dataset=dict(pipeline=test_pipeline))
test_dataloader = val_dataloader
model = dict(bev_head=dict(
    _delete_=True, type='GaussianLSSBEVSegHead', in_channels=128, groups=(),
    map_layers=map_layers, map_towers='per_layer', seg_prior=None, conv_init='pytorch',
    loss_map=dict(type='GaussianLSSFocalLoss', alpha=-1.0, gamma=2.0, loss_weight=1.0)))
val_evaluator = dict(classes=list(map_layers), min_visibility=0)
test_evaluator = val_evaluator
default_hooks = dict(checkpoint=dict(save_best='mean/iou_max', rule='greater'))
