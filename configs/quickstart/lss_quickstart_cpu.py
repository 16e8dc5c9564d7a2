# The LSS baseline at the quickstart's CPU size: only the view transformer differs from
# gaussianlss_quickstart_cpu.py (`tools/quickstart.py --view-transform LSSBaselineTransform`).
_base_ = './gaussianlss_quickstart_cpu.py'
image_size = {{_base_.image_size}}
bev_range = {{_base_.bev_range}}
channels = {{_base_.channels}}
model = dict(view_transform=dict(
    _delete_=True, type='LSSBaselineTransform', in_channels=channels, out_channels=channels,
    image_size=image_size, depth_range=(1.0, 35.0), num_depth_bins=32, mid_channels=channels,
    num_res_blocks=1, bev_range=bev_range, bev_scales=(96, )))
