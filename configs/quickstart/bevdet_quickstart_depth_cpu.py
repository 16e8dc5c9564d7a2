# bevdet_quickstart_cpu.py with LiDAR depth supervision (BEVDepth's): the view transformer's
# depth distributions learn from the LiDAR depth of each feature pixel (GaussianLSSLidarDepth,
# GaussianLSSDepthLoss) besides the detection losses. The model stays camera-only: the points
# are read in training only, for the target.
_base_ = ['./bevdet_quickstart_cpu.py']
train_pipeline = [dict(type='LoadPointsFromFile', coord_type='LIDAR', load_dim=5, use_dim=3),
                  *_base_.train_pipeline[:4],  # images, boxes, image and BEV augmentation
                  dict(type='GaussianLSSLidarDepth', feature_stride=8),
                  *_base_.train_pipeline[4:]]
# the dataset resolves the LiDAR file only with use_lidar
train_dataloader = dict(dataset=dict(pipeline=train_pipeline,
                                     modality=dict(use_camera=True, use_lidar=True)))
model = dict(depth_loss=dict(type='GaussianLSSDepthLoss', loss_weight=3.0))
