# Detection + BEV segmentation from one GaussianLSS BEV: the detector of
# gaussianlss_r50_256x704_bevdet_nus.py plus a U-Net decoder and GaussianLSSBEVSegHead
# (vehicle segmentation/centerness/offset and the four map layers) on the same view
# transformer output (128 x 128, 0.8 m; the segmentation targets are built on that grid).
# Evaluated with NuScenesMetric (NDS/mAP) and BEVIoUMetric. Needs the nuScenes map expansion
# in data/nuscenes/maps/expansion/.
_base_ = './gaussianlss_r50_256x704_bevdet_nus.py'
bev_range = _base_.bev_range
bev_resolution = 0.8
map_layers = ('drivable_area', 'ped_crossing', 'walkway', 'divider')
seg_stages = [
    dict(type='GaussianLSSBEVTargets', bev_range=bev_range, resolution=bev_resolution),
    dict(type='GaussianLSSMapLayers', data_root=_base_.data_root, layers=map_layers,
         bev_range=bev_range, resolution=bev_resolution),
]
# the base pipelines with the segmentation stages after the BEV augmentation (before the box
# filters: they do not filter the category/visibility arrays); at test also the annotations
train_pipeline = [*_base_.train_pipeline[:4], *seg_stages, *_base_.train_pipeline[4:]]
test_pipeline = [_base_.test_pipeline[0], dict(type='LoadGaussianLSSAnnotations3D'),
                 *_base_.test_pipeline[1:3], *seg_stages, _base_.test_pipeline[3]]
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
# the segmentation protocol (CVT/GaussianLSS) scores every annotated box, with or without
# LiDAR points; the detection metric reads its ground truth from the devkit instead
val_dataloader = dict(dataset=dict(pipeline=test_pipeline, with_ann_in_test=True,
                                   keep_empty_boxes=True))
test_dataloader = val_dataloader

model = dict(
    seg_decoder=dict(type='GaussianLSSUNetDecoder', in_channels=_base_.bev_channels,
                     channels=(64, 64, 128), out_channels=64, num_blocks=2),
    seg_head=dict(
        type='GaussianLSSBEVSegHead', in_channels=64, groups=('vehicle', ),
        map_layers=map_layers, with_seg=True, with_center=True, with_offset=True,
        loss_seg=dict(type='GaussianLSSFocalLoss', alpha=-1.0, gamma=2.0, loss_weight=1.0),
        loss_center=dict(type='GaussianLSSCenternessLoss', loss_weight=2.0),
        loss_offset=dict(type='GaussianLSSOffsetLoss', loss_weight=0.1),
        loss_map=dict(type='GaussianLSSFocalLoss', loss_weight=1.0)))

val_evaluator = [
    _base_.val_evaluator,
    dict(type='BEVIoUMetric', classes=['vehicle', *map_layers], min_visibility=0),
]
test_evaluator = val_evaluator
