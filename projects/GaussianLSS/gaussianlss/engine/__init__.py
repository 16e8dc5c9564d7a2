"""Training-loop pieces (mmengine hooks) of the plugin."""
