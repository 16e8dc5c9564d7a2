# Paper: not in the paper. gaussianlss_bevfusion_camera_nus.py shrunk to run one training step
# on a CPU on the synthetic nuScenes set (data/nuscenes_synthetic/, 400x225 images): a small
# ResNet-18 (random weights) instead of Swin-T, 64x192 images (multiples of the data
# preprocessor's pad_size_divisor 32, as BEVFusion's 256x704), narrow BEV encoder and head,
# 50 proposals. The grid is the full config's (+-54 m, 180 x 180) and the pipeline BEVFusion's
# with its image resize scaled to the 400-pixel-wide images. Needs what the full config needs
# (MMDET3D_ROOT, projects.BEVFusion importable); tests/detectors/test_bevfusion_camera.py runs it.
_base_ = ['./gaussianlss_bevfusion_camera_nus.py']

image_size = (64, 192)
data_root = 'data/nuscenes_synthetic/'
resnet_channels = [128, 256, 512]  # ResNet-18 stages 2-4 (strides 8, 16, 32)
model = dict(
    img_backbone=dict(_delete_=True, type='mmdet.ResNet', depth=18, num_stages=4,
                      out_indices=(1, 2, 3), norm_eval=False, init_cfg=None),
    img_neck=dict(in_channels=resnet_channels, out_channels=32),
    view_transform=dict(in_channels=32, out_channels=16, image_size=image_size,
                        mid_channels=16, num_res_blocks=1),
    pts_backbone=dict(in_channels=16, out_channels=[16, 32], layer_nums=[1, 1]),
    pts_neck=dict(in_channels=[16, 32], out_channels=[16, 16]),
    bbox_head=dict(in_channels=32, hidden_channel=32, num_proposals=50,
                   decoder_layer=dict(
                       self_attn_cfg=dict(embed_dims=32, num_heads=2),
                       cross_attn_cfg=dict(embed_dims=32, num_heads=2),
                       ffn_cfg=dict(embed_dims=32, feedforward_channels=64),
                       pos_encoding_cfg=dict(num_pos_feats=32))))


def _resized(stages, resize_lim):
    return [dict(t, final_dim=list(image_size), resize_lim=resize_lim)
            if t['type'] == 'ImageAug3D' else t for t in stages]


# BEVFusion resizes 1600-pixel-wide images by 0.38-0.55 (0.48 at test) for a 704-pixel-wide
# input; the same factors relative to a 192-pixel input from 400-pixel images
_scale = 1600 / 400 * 192 / 704
train_pipeline = _resized(_base_.train_pipeline, [0.38 * _scale, 0.55 * _scale])
test_pipeline = _resized(_base_.test_pipeline, [0.48 * _scale] * 2)
train_dataloader = dict(batch_size=1, num_workers=0, persistent_workers=False,
                        dataset=dict(dataset=dict(data_root=data_root, pipeline=train_pipeline)))
val_dataloader = dict(batch_size=1, num_workers=0, persistent_workers=False,
                      dataset=dict(data_root=data_root, pipeline=test_pipeline))
test_dataloader = val_dataloader
val_evaluator = dict(data_root=data_root, ann_file=data_root + 'nuscenes_infos_val.pkl')
test_evaluator = val_evaluator
