"""The code the command-line tools of ``tools/`` import, beside the plugin: not a plugin itself.

- :mod:`.benchmark_utils`: the benchmarks' inputs (random images with the synthetic rig's
  cameras, or a config's first test batch), process memory counters and the machine;
- :mod:`.depth_uncertainty`: the depth distributions against LiDAR (targets, metrics, the
  model run that pairs them);
- :mod:`.figures`: the pictures of a prediction and of a data sample (``tools/misc/visualize.py``,
  the quickstart's picture, ``tools/misc/browse_dataset.py``);
- :mod:`.plots`: the line plots of the analysis tools (matplotlib).

It registers nothing and holds nothing a config builds. The imports go one way: the tools
import this package, this package imports the plugin (``projects.GaussianLSS.gaussianlss``,
what configs import), and the plugin never imports this package. Installed with the plugin
(``setup.py``), so a tool finds it without a ``sys.path`` edit.
"""
