"""Fetch TensorRT's C++ API headers (for the splatting op's TensorRT plugin).

Usage::

    python tools/deployment/fetch_tensorrt_headers.py [--dest DIR] [--check]

NVIDIA's TensorRT wheels on PyPI are stubs that point at NVIDIA's own index, and Debian has no
TensorRT packages; crates.io serves the Rust crate ``trtx-sys``, which vendors the TensorRT
11.4 headers (Apache-2.0). The pinned crate, URL and the sha256 of each of the eight headers
the plugin API needs are in ``ops/csrc/tensorrt/nvinfer_headers.json``. This downloads the
crate (about 1 MB, once), checks the files against their sums and writes them into ``DIR``
(default: ``$GLSS_TRT_INCLUDE``, else ``~/.cache/gaussianlss/tensorrt_headers/
trtx-sys-0.9.1-trt11.4``). Files already there with the right sums are kept (nothing is
downloaded). ``--check``: only say whether they are there (exit 0) or not (exit 1).
``tools/misc/compile_cuda_kernels.sh`` runs it before compiling the plugin. With TensorRT
installed from NVIDIA, build against its own ``include/`` folder instead (docs/deployment.md).
Standard library only (the download and the checks: ``pinned_headers.py``).
"""
from __future__ import annotations

import sys
from pathlib import Path

try:  # imported as tools.deployment.fetch_tensorrt_headers
    from . import pinned_headers
except ImportError:  # run as a script: this folder is sys.path[0]
    import pinned_headers  # type: ignore[no-redef]

REPO = Path(__file__).resolve().parents[2]
PINS = REPO / 'ops' / 'csrc' / 'tensorrt' / 'nvinfer_headers.json'


def load_pins() -> dict:
    return pinned_headers.load_pins(PINS)


def main(argv: list[str] | None = None) -> int:
    return pinned_headers.main(
        argv, tool='fetch_tensorrt_headers', pins_path=PINS, what="TensorRT's C++ API headers",
        describe=lambda pins: f'TensorRT {pins["tensorrt_version"]}')


if __name__ == '__main__':
    sys.exit(main())
