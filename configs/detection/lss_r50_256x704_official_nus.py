# The LSS baseline (depth x context, sum pooling) in the authors' detector: the same ResNet-50,
# necks, 200 x 200 BEV over +-50 m with 256 channels and the Conv7x7 + Conv3x3 after it, the
# same GaussianLSSSparseQueryHead, data and schedule as gaussianlss_r50_256x704_official_nus.py;
# only the view transformer differs. Its lifting options are GaussianLSS's (branch conv biases,
# the ray and position embeddings added to the Gaussians' features, k, the opacity threshold),
# so the one-line `model.view_transform.type=LSSBaselineTransform` swap does not apply here:
# the transformer is given whole. LSS's one depth x context branch has the same width and no
# bottlenecks.
_base_ = './gaussianlss_r50_256x704_official_nus.py'
model = dict(view_transform=dict(
    _delete_=True, type='LSSBaselineTransform', in_channels=2 * _base_.fpn_channels,
    out_channels=_base_.embed_dims, image_size=_base_.image_size, depth_range=(1.0, 61.0),
    num_depth_bins=64, bev_range=_base_.bev_range, bev_scales=(200, ), mid_channels=256,
    num_res_blocks=0, bev_convs=(7, 3)))
