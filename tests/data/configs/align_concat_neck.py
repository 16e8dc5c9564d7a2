# The smallest config that goes through the plugin's registration path: custom_imports
# registers the package, then MODELS.build finds the neck by name.
custom_imports = dict(imports=['projects.GaussianLSS.gaussianlss'], allow_failed_imports=False)
default_scope = 'mmdet3d'

model = dict(type='AlignConcatNeck', in_channels=[56, 160], out_channels=64, in_indices=[0, 1], num_convs=2)
