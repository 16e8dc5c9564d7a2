"""Fetch ONNX Runtime's C API header (for the splatting op's ONNX Runtime custom-op library).

Usage::

    python tools/deployment/fetch_onnxruntime_headers.py [--dest DIR] [--check]

The onnxruntime wheel ships no C/C++ headers. The Go module proxy serves the Go module
``github.com/yalue/onnxruntime_go``, which carries ``onnxruntime_c_api.h`` (and
``onnxruntime_ep_c_api.h``, which it includes); the pinned module version, URL and the
sha256 of each file are in ``ops/csrc/onnxruntime/c_api_header.json``. This downloads the
module zip (about 23 MB, once), checks both files against their sums and writes them into
``DIR`` (default: ``$GLSS_ORT_INCLUDE``, else ``~/.cache/gaussianlss/onnxruntime_c_api/
onnxruntime_go-v1.27.0``), where ``setup.py`` looks for them. Files already there with the
right sums are kept (nothing is downloaded). ``--check``: only say whether they are there
(exit 0) or not (exit 1). ``tools/bootstrap.sh`` runs it before building the extension.
Standard library only (the download and the checks: ``pinned_headers.py``).
"""
from __future__ import annotations

import sys
from pathlib import Path

try:  # imported as tools.deployment.fetch_onnxruntime_headers
    from . import pinned_headers
except ImportError:  # run as a script: this folder is sys.path[0]
    import pinned_headers  # type: ignore[no-redef]

REPO = Path(__file__).resolve().parents[2]
PINS = REPO / 'ops' / 'csrc' / 'onnxruntime' / 'c_api_header.json'

default_dest = pinned_headers.default_dest
present = pinned_headers.present
sha256 = pinned_headers.sha256


def load_pins() -> dict:
    return pinned_headers.load_pins(PINS)


def fetch(dest: Path, pins: dict, timeout: float = 120.0) -> Path:
    """Download the module zip, check and extract the pinned files into ``dest``.

    Raises:
        RuntimeError: the download failed or a file's sum differs from the pin.
    """
    return pinned_headers.fetch(dest, pins, str(PINS.relative_to(REPO)), timeout)


def main(argv: list[str] | None = None) -> int:
    return pinned_headers.main(
        argv, tool='fetch_onnxruntime_headers', pins_path=PINS,
        what="ONNX Runtime's C API header",
        describe=lambda pins: f'ORT_API_VERSION {pins["ort_api_version"]}')


if __name__ == '__main__':
    sys.exit(main())
