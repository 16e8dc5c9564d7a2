"""Model converters: the authors' checkpoints onto this repository's configs."""
