# CPU-sized version of the authors' detector (configs/detection/
# gaussianlss_r50_256x704_official_nus.py) on the synthetic nuScenes, with everything else of
# the BEVDet quickstart (bevdet_quickstart_cpu.py: RegNetX-200MF, 96x256 images, 32-channel
# image features, the same data, pipeline, schedule and NuScenesMetric), so that the three
# quickstart detectors differ only in their model:
#   their lifting (one 3x3 conv + 1x1 per branch, ray and position embeddings, one render,
#   Conv7x7 + Conv3x3 after it) on a 64 x 64 BEV over +-51.2 m with 64 channels, no BEV
#   encoder, then GaussianLSSSparseQueryHead shrunk: 100 grid queries (10 x 10), the shared
#   layer applied 6 times, D = 64 (4 heads, 4 points, FFN 128), 3 denoising groups.
# The lifting options are GaussianLSS's (LSS takes none of them), so there is no one-line LSS
# swap here; configs/detection/lss_r50_256x704_official_nus.py shows the full-size LSS version.
_base_ = ['./bevdet_quickstart_cpu.py', '../_base_/models/sparse_query_head.py']
bev_channels = 64
head_range = [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]  # = the quickstart BEV and object filter
model = dict(
    type='GaussianLSSBEVFormerDet',
    view_transform=dict(out_channels=bev_channels, bev_scales=(_base_.bev_grid, ),
                        **_base_.detection_lifting),
    bev_backbone=None,
    bev_neck=None,
    bbox_head=dict(
        _base_.sparse_query_head, _delete_=True, in_channels=bev_channels,
        point_cloud_range=head_range, num_query=100, embed_dims=64, num_heads=4,
        feedforward_channels=128, num_dn_groups=3,
        dropout=0.0),  # a short run underfits; dropout only slows it down
    train_cfg=None,  # the head's own assigner (code-weighted L1 cost)
    # top 300 without the 0.05 threshold, as bevformer_quickstart_cpu.py: after a short run
    # most scores are under 0.05 and the devkit fails on a submission without any box
    test_cfg=dict(_delete_=True, max_num=300, score_threshold=0.0))

# 2e-3, not the BEVDet quickstart's 5e-3 (its query_head_lr and query_head_schedule)
optim_wrapper = dict(optimizer=dict(lr=_base_.query_head_lr))
param_scheduler = _base_.query_head_schedule
