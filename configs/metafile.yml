# Model index of this repository in mmdet3d's metafile format (configs/<algo>/metafile.yml).
# Every number here is the paper's or the authors' (Toward Real-world BEV Perception, CVPR
# 2025, arXiv 2504.01957; HCIS-Lab/GaussianLSS and HCIS-Lab/GaussianLSS-3D-Detection), quoted
# from where 'Results Source' says; none was measured with this repository. 'Weights' are the
# authors' released files in their format: convert them first with the command of
# 'Weights Conversion', then evaluate with tools/test.py CONFIG CONVERTED.pth. Entries without
# Results are configs that neither the paper nor the authors report a number for. Not listed:
# the -mini / _cpu variants and configs/quickstart/ (CPU-sized, synthetic data).
Collections:
  - Name: GaussianLSS
    Metadata:
      Training Data: nuScenes
      Training Techniques:
        - AdamW
      Architecture:
        - GaussianLSSTransform
    Paper:
      URL: https://arxiv.org/abs/2504.01957
      Title: 'Toward Real-world BEV Perception: Depth Uncertainty Estimation via Gaussian Splatting'
    README: README.md
    Code:
      URL: https://github.com/HCIS-Lab/GaussianLSS
  - Name: GaussianLSS-3D-Detection
    Metadata:
      Training Data: nuScenes
      Training Techniques:
        - AdamW
      Architecture:
        - GaussianLSSTransform
    Paper:
      URL: https://arxiv.org/abs/2504.01957
      Title: 'Toward Real-world BEV Perception: Depth Uncertainty Estimation via Gaussian Splatting'
    README: docs/detection.md
    Code:
      URL: https://github.com/HCIS-Lab/GaussianLSS-3D-Detection

Models:
  - Name: gaussianlss_effb4_224x480_vehicle
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Table 1, not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 38.3

  - Name: gaussianlss_effb4_224x480_vehicle_vis
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_vis.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: '>= 2 (40 % visible)'
      Results Source: 'paper Table 1, not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 42.8

  - Name: gaussianlss_effb4_448x800_vehicle
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_448x800_vehicle.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 448x800
      Visibility: 'all'
      Results Source: 'paper Table 1, not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 40.6

  - Name: gaussianlss_effb4_448x800_vehicle_vis
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_448x800_vehicle_vis.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 448x800
      Visibility: '>= 2 (40 % visible)'
      Results Source: 'paper Table 1, not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 46.1

  - Name: gaussianlss_effb4_224x480_vehicle_official
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_official.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'the authors'' README checkpoint table (HCIS-Lab/GaussianLSS) and paper Table 1, not measured here'
      Weights Conversion: 'python tools/model_converters/convert_official_checkpoint.py effb4_224_480_1.ckpt effb4_224_480_1.pth'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (authors): 38.3
    Weights: https://github.com/HCIS-Lab/GaussianLSS/releases/download/checkpoints/effb4_224_480_1.ckpt

  - Name: gaussianlss_effb4_224x480_vehicle_official_50e
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_official_50e.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Table 1 (the paper''s 50 epochs; their checkpoint comes from the 360,000-step run), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 38.3

  - Name: gaussianlss_effb4_224x480_vehicle_vis_official
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_vis_official.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: '>= 2 (40 % visible)'
      Results Source: 'the authors'' README checkpoint table (HCIS-Lab/GaussianLSS) and paper Table 1, not measured here'
      Weights Conversion: 'python tools/model_converters/convert_official_checkpoint.py effb4_224_480_2.ckpt effb4_224_480_2.pth --config configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_vis_official.py'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (authors): 42.8
    Weights: https://github.com/HCIS-Lab/GaussianLSS/releases/download/checkpoints/effb4_224_480_2.ckpt

  - Name: gaussianlss_effb4_224x480_pedestrian
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_pedestrian.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: '>= 2 (40 % visible)'
      Results Source: 'paper Table 2, not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          pedestrian IoU (paper): 18.0

  - Name: gaussianlss_effb4_224x480_pedestrian_official
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_pedestrian_official.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: '>= 2 (40 % visible)'
      Results Source: 'paper Table 2 (no pedestrian checkpoint released), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          pedestrian IoU (paper): 18.0

  - Name: gaussianlss_effb4_224x480_map
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_map.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Results Source: 'paper supplementary table "Map Segmentation Comparisons", not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          drivable area IoU (paper): 76.3
          pedestrian crossing IoU (paper): 46.3
          walkway IoU (paper): 50.2
          divider IoU (paper): 38.7

  - Name: gaussianlss_effb4_224x480_map_official
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_map_official.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480

  - Name: gaussianlss_effb4_224x480_all_classes
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_all_classes.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'pedestrians >= 2 (40 % visible), vehicles and map layers unfiltered'

  - Name: gaussianlss_effb4_224x480_vehicle_depth1-61m_32bins
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_depth1-61m_32bins.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper supplementary table "Ablation study on depth settings", not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 37.7

  - Name: gaussianlss_effb4_224x480_vehicle_depth1-61m_64bins
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_depth1-61m_64bins.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper supplementary table "Ablation study on depth settings", not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 38.3

  - Name: gaussianlss_effb4_224x480_vehicle_depth1-61m_128bins
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_depth1-61m_128bins.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper supplementary table "Ablation study on depth settings", not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 37.8

  - Name: gaussianlss_effb4_224x480_vehicle_depth0.5-71m_32bins
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_depth0.5-71m_32bins.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper supplementary table "Ablation study on depth settings", not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 37.7

  - Name: gaussianlss_effb4_224x480_vehicle_depth0.5-71m_64bins
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_depth0.5-71m_64bins.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper supplementary table "Ablation study on depth settings", not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 37.9

  - Name: gaussianlss_effb4_224x480_vehicle_depth0.5-71m_128bins
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_depth0.5-71m_128bins.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper supplementary table "Ablation study on depth settings", not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 37.6

  - Name: gaussianlss_effb4_224x480_vehicle_k025
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_k025.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Figure 4 (the plotted value), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 37.4

  - Name: gaussianlss_effb4_224x480_vehicle_k05
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_k05.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Figure 4 (the plotted value), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 38.0

  - Name: gaussianlss_effb4_224x480_vehicle_k075
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_k075.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Figure 4 (the plotted value), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 37.5

  - Name: gaussianlss_effb4_224x480_vehicle_k10
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_k10.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Figure 4 (the plotted value), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 38.3

  - Name: gaussianlss_effb4_224x480_vehicle_k125
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_k125.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Figure 4 (the plotted value), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 37.5

  - Name: gaussianlss_effb4_224x480_vehicle_k15
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_k15.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Figure 4 (the plotted value), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 36.8

  - Name: gaussianlss_effb4_224x480_vehicle_k175
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_k175.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Figure 4 (the plotted value), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 34.5

  - Name: gaussianlss_effb4_224x480_vehicle_k20
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_k20.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Figure 4 (the plotted value), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 25.6

  - Name: gaussianlss_effb4_224x480_vehicle_predicted_extent
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_predicted_extent.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      Results Source: 'paper Figure 4 (the plotted value), not measured here'
    Results:
      - Task: BEV Semantic Segmentation
        Dataset: nuScenes
        Metrics:
          vehicle IoU (paper): 37.0

  - Name: gaussianlss_r50_224x480_vehicle
    In Collection: GaussianLSS
    Config: configs/gaussianlss/gaussianlss_r50_224x480_vehicle.py
    Metadata:
      Backbone: 'ResNet-50'
      Resolution: 224x480
      Visibility: 'all'

  - Name: lss_effb4_224x480_vehicle
    In Collection: GaussianLSS
    Config: configs/gaussianlss/lss_effb4_224x480_vehicle.py
    Metadata:
      Backbone: 'EfficientNet-B4'
      Resolution: 224x480
      Visibility: 'all'
      View Transform: 'LSSBaselineTransform (baseline)'

  - Name: gaussianlss_r50_256x704_official_nus
    In Collection: GaussianLSS-3D-Detection
    Config: configs/detection/gaussianlss_r50_256x704_official_nus.py
    Metadata:
      Backbone: 'ResNet-50 (nuImages init)'
      Resolution: 256x704
      Results Source: 'the header of the authors'' configs/r50_nuimg_704x256.py (HCIS-Lab/GaussianLSS-3D-Detection), nuScenes val, not measured here; the paper''s detection table gives NDS 34.0 / mAP 26.6'
      Weights Conversion: 'python tools/model_converters/convert_official_checkpoint.py gaussianlss_r50.pth gaussianlss_r50_converted.pth'
    Results:
      - Task: 3D Object Detection
        Dataset: nuScenes
        Metrics:
          NDS (authors): 35.6
          mAP (authors): 28.3
    Weights: https://drive.google.com/file/d/1ZjzF5tGxNwSobTVexOnVc4r9svGPbErt/view?usp=sharing

  - Name: gaussianlss_r50_256x704_bevdet_nus
    In Collection: GaussianLSS-3D-Detection
    Config: configs/detection/gaussianlss_r50_256x704_bevdet_nus.py
    Metadata:
      Backbone: 'ResNet-50 (nuImages init)'
      Resolution: 256x704

  - Name: lss_r50_256x704_bevdet_nus
    In Collection: GaussianLSS-3D-Detection
    Config: configs/detection/lss_r50_256x704_bevdet_nus.py
    Metadata:
      Backbone: 'ResNet-50 (nuImages init)'
      Resolution: 256x704

  - Name: gaussianlss_r50_256x704_bevdet_vehicle-map_nus
    In Collection: GaussianLSS-3D-Detection
    Config: configs/detection/gaussianlss_r50_256x704_bevdet_vehicle-map_nus.py
    Metadata:
      Backbone: 'ResNet-50 (nuImages init)'
      Resolution: 256x704

  - Name: gaussianlss_r50_256x704_bevformer_nus
    In Collection: GaussianLSS-3D-Detection
    Config: configs/detection/gaussianlss_r50_256x704_bevformer_nus.py
    Metadata:
      Backbone: 'ResNet-50 (nuImages init)'
      Resolution: 256x704

  - Name: lss_r50_256x704_bevformer_nus
    In Collection: GaussianLSS-3D-Detection
    Config: configs/detection/lss_r50_256x704_bevformer_nus.py
    Metadata:
      Backbone: 'ResNet-50 (nuImages init)'
      Resolution: 256x704

  - Name: gaussianlss_bevfusion_camera_nus
    In Collection: GaussianLSS-3D-Detection
    Config: configs/bevfusion/gaussianlss_bevfusion_camera_nus.py
    Metadata:
      Backbone: 'Swin-T (ImageNet init, mmdetection3d projects/BEVFusion)'
      Resolution: 256x704

  - Name: lss_r50_256x704_official_nus
    In Collection: GaussianLSS-3D-Detection
    Config: configs/detection/lss_r50_256x704_official_nus.py
    Metadata:
      Backbone: 'ResNet-50 (nuImages init)'
      Resolution: 256x704
