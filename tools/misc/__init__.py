"""Miscellaneous tools: the environment check (check_env.py, run by tools/bootstrap.sh), the
CUDA build checks, and the pictures of a dataset (browse_dataset.py) and of a model's
predictions (visualize.py)."""
