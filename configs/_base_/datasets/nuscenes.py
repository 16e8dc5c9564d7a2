# nuScenes as both dataset configs read it (nuscenes_bev_vehicle.py for BEV segmentation,
# nuscenes_det.py for detection): the dataset class, the data root, the six cameras in the
# order of the BEV models, the train/val info files, 4 samples and 4 workers per GPU. The
# children add their pipelines, metainfo, box rules and metric.
dataset_type = 'GaussianLSSNuScenesDataset'
data_root = 'data/nuscenes/'
camera_order = ['CAM_FRONT_LEFT', 'CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_BACK_LEFT', 'CAM_BACK',
                'CAM_BACK_RIGHT']
backend_args = None

train_dataloader = dict(
    batch_size=4,  # x 2 GPUs = the paper's batch 8
    num_workers=4,
    persistent_workers=True,
    # DefaultSampler whose indices carry per-sample seeds (seed, epoch, index): the
    # augmentation does not depend on the worker processes, and a resumed run repeats it
    # exactly (docs/reliability.md)
    sampler=dict(type='GaussianLSSSeededSampler', shuffle=True),
    dataset=dict(
        type=dataset_type, data_root=data_root, ann_file='nuscenes_infos_train.pkl',
        test_mode=False, filter_empty_gt=False,  # samples without boxes are valid samples
        box_type_3d='LiDAR', backend_args=backend_args))
val_dataloader = dict(
    batch_size=4,
    num_workers=4,
    persistent_workers=True,
    drop_last=False,
    sampler=dict(type='DefaultSampler', shuffle=False),
    dataset=dict(
        type=dataset_type, data_root=data_root, ann_file='nuscenes_infos_val.pkl',
        test_mode=True, box_type_3d='LiDAR', backend_args=backend_args))
test_dataloader = val_dataloader
