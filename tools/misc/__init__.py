"""Miscellaneous tools: the environment (bootstrap, check), the CUDA build checks, and the
pictures of a dataset (browse_dataset.py) and of a model's predictions (visualize.py)."""
