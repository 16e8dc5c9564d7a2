# The authors' detection head and lifting options, as variables (no `model`, so that a config
# can list this file next to the base that defines its model): GaussianLSSSparseQueryHead
# (900 grid-initialised box queries, one SparseBEV-style layer applied 6 times, scale-adaptive
# self-attention, mmcv MultiScaleDeformableAttention into the BEV, 10 denoising groups, code
# weights (2, 2, 1, ...) in loss and matching cost; the head's own assigner, so the detector's
# train_cfg stays None) and the options of GaussianLSSTransform that give their encoder (one
# 3x3 conv with bias + 1x1 per branch, ray and position embeddings added to the Gaussians'
# features, Conv7x7 + Conv3x3 after the render). Used by
# configs/detection/gaussianlss_r50_256x704_official_nus.py and, shrunk to CPU size, by
# configs/quickstart/official_quickstart_cpu.py.
sparse_query_head_range = [-50.0, -50.0, -5.0, 50.0, 50.0, 3.0]
sparse_query_head = dict(
    type='GaussianLSSSparseQueryHead', in_channels=256, num_classes=10,
    num_query=900, embed_dims=256, num_layers=6, num_heads=8, num_points=4,
    feedforward_channels=512, dropout=0.1, point_cloud_range=sparse_query_head_range,
    num_reg_fcs=2, code_weights=[2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
    num_dn_groups=10, dn_box_noise=0.5, dn_label_noise=0.5, dn_weight=1.0,
    bbox_coder=dict(type='GaussianLSSNMSFreeCoder',
                    post_center_range=[-61.2, -61.2, -10.0, 61.2, 61.2, 10.0],
                    max_num=300, score_threshold=0.05, num_classes=10),
    loss_cls=dict(type='mmdet.FocalLoss', use_sigmoid=True, gamma=2.0, alpha=0.25,
                  loss_weight=2.0),
    loss_bbox=dict(type='mmdet.L1Loss', loss_weight=0.25))
# merged into a GaussianLSSTransform config: their GaussianLSSTransformerEncoder's structure
# (the widths, depth bins and render grid stay with the config)
detection_lifting = dict(
    num_res_blocks=0, branch_conv_bias=(True, True, True), ray_embedding=dict(),
    position_embedding=dict(), bev_convs=(7, 3))
