# CPU-sized BEVFormer-style query detector on the synthetic nuScenes: the BEVDet quickstart
# (bevdet_quickstart_cpu.py: RegNetX-200MF, 96x256 images, 32 channels, BEV +-51.2 m at
# 1.6 m = 64 x 64, a two-stage SECOND encoder, the same data, schedule and NuScenesMetric)
# with the query head of _base_/models/bevformer_query_head.py instead of CenterHead, shrunk
# to CPU size: 100 queries, 2 decoder layers, D = 64 (4 heads, 4 points, FFN 128). The LSS
# baseline at this size: --cfg-options model.view_transform.type=LSSBaselineTransform
_base_ = ['./bevdet_quickstart_cpu.py', '../_base_/models/bevformer_query_head.py']
model = dict(
    type='GaussianLSSBEVFormerDet',
    bbox_head=dict(
        _base_.query_head, _delete_=True,
        in_channels=64,  # the quickstart SECONDFPN: 2 x 32
        num_query=100, embed_dims=64, num_layers=2, num_heads=4, feedforward_channels=128,
        dropout=0.0),  # a short run underfits; dropout only slows it down
    train_cfg=dict(_base_.query_train_cfg, _delete_=True),
    # NMS-free top 300 without the 0.05 threshold: after a few hundred steps from the 1 % focal
    # prior most scores are still under 0.05, and the devkit's evaluation fails on a
    # submission without any box (nuscenes.eval.common.loaders: 'Invalid box type: None')
    test_cfg=dict(_delete_=True, max_num=300, score_threshold=0.0))

# 2e-3, not the BEVDet quickstart's 5e-3 (its query_head_lr and query_head_schedule)
optim_wrapper = dict(optimizer=dict(lr=_base_.query_head_lr))
param_scheduler = _base_.query_head_schedule
