# Runtime of the CPU quickstarts: default_runtime.py with the gloo backend (no NCCL without a
# GPU), a log line every 10 iterations and one checkpoint kept (the leaf saves it at the end),
# no iteration checkpoints (minutes-long runs; interval -1: off), no total-batch warning (the
# quickstarts' small batches are their own, not a recipe's).
_base_ = './default_runtime.py'
default_hooks = dict(logger=dict(interval=10), checkpoint=dict(max_keep_ckpts=1),
                     iter_checkpoint=dict(interval=-1), total_batch=dict(enabled=False))
log_processor = dict(window_size=10)
env_cfg = dict(dist_cfg=dict(backend='gloo'))
