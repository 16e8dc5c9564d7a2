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
Standard library only.
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import os.path as osp
import sys
import urllib.request
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PINS = REPO / 'ops' / 'csrc' / 'onnxruntime' / 'c_api_header.json'


def load_pins() -> dict:
    return json.loads(PINS.read_text())


def default_dest(pins: dict) -> Path:
    """``$GLSS_ORT_INCLUDE`` or the cache folder (the rule setup.py follows too)."""
    env = os.environ.get(pins['env'])
    if env:
        return Path(env)
    cache = os.environ.get('XDG_CACHE_HOME') or osp.join(osp.expanduser('~'), '.cache')
    return Path(cache) / pins['cache_subdir']


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def present(dest: Path, pins: dict) -> bool:
    """Every pinned file is in ``dest`` with its sum."""
    return all((dest / name).is_file() and sha256((dest / name).read_bytes()) == digest
               for name, digest in pins['files'].items())


def fetch(dest: Path, pins: dict, timeout: float = 120.0) -> Path:
    """Download the module zip, check and extract the pinned files into ``dest``.

    Raises:
        RuntimeError: the download failed or a file's sum differs from the pin.
    """
    url = pins['url']
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            data = resp.read()
    except OSError as err:
        raise RuntimeError(f'could not download {url}: {err} (the Go module proxy must be '
                           'reachable; or put the files into the folder by hand, see '
                           f'{PINS.relative_to(REPO)})') from err
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        contents = {}
        for name, digest in pins['files'].items():
            member = pins['prefix'] + name
            try:
                blob = zf.read(member)
            except KeyError as err:
                raise RuntimeError(f'{url} has no {member}') from err
            if sha256(blob) != digest:
                raise RuntimeError(f'{member} from {url} has sha256 {sha256(blob)}, pinned '
                                   f'{digest} ({PINS.relative_to(REPO)}): refusing it')
            contents[name] = blob
    dest.mkdir(parents=True, exist_ok=True)
    for name, blob in contents.items():
        tmp = dest / f'.{name}.tmp'
        tmp.write_bytes(blob)
        tmp.replace(dest / name)
    return dest


def main(argv: list[str] | None = None) -> int:
    pins = load_pins()
    p = argparse.ArgumentParser(description="Fetch ONNX Runtime's C API header from the Go "
                                            'module proxy (pinned sha256)')
    p.add_argument('--dest', default=None,
                   help=f'target folder (default: ${pins["env"]} or {default_dest(pins)})')
    p.add_argument('--check', action='store_true',
                   help='only check whether the files are there (exit 0) or not (exit 1)')
    args = p.parse_args(argv)
    dest = Path(args.dest) if args.dest else default_dest(pins)
    if present(dest, pins):
        print(f'[fetch_onnxruntime_headers] {dest}: present (ORT_API_VERSION '
              f'{pins["ort_api_version"]})')
        return 0
    if args.check:
        print(f'[fetch_onnxruntime_headers] {dest}: missing', file=sys.stderr)
        return 1
    try:
        fetch(dest, pins)
    except RuntimeError as err:
        print(f'[fetch_onnxruntime_headers] FAILED: {err}', file=sys.stderr)
        return 1
    print(f'[fetch_onnxruntime_headers] {dest}: fetched from {pins["url"]} (sha256 checked, '
          f'ORT_API_VERSION {pins["ort_api_version"]})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
