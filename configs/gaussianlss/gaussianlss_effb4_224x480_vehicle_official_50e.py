# Paper Table 1, GaussianLSS (EN-b4), vehicle, 224x480, no visibility filtering: 38.3 IoU, with
# the authors' code's recipe at the paper's length: the paper trains "for 50 epochs" at a total
# batch of 8, their code (HCIS-Lab/GaussianLSS config/config.yaml: trainer.max_steps 360000,
# 4 per GPU, 2 RTX 4090 in their README) for 360,000 steps, about 102 epochs of the 28,130
# training samples. gaussianlss_effb4_224x480_vehicle_official.py is the code's length; this
# config is that one with only the schedule changed: their OneCycle (max 3e-4, div 3, 5 %
# linear warm-up, final div 20, linear) over 50 epochs at batch 8, 50 x 3,517 = 175,850
# steps. docs/reproduction.md.
_base_ = './gaussianlss_effb4_224x480_vehicle_official.py'
max_iters = 50 * _base_.val_interval  # 3,517 iterations per epoch at a total batch of 8
param_scheduler = [
    dict(type='OneCycleLR', eta_max=_base_.lr, total_steps=max_iters, pct_start=0.05,
         div_factor=3.0, final_div_factor=20.0, anneal_strategy='linear', by_epoch=False,
         begin=0, end=max_iters),
]
train_cfg = dict(max_iters=max_iters)
