"""Download C/C++ headers from a package registry, checked against pinned sha256 sums.

The shared code of ``fetch_onnxruntime_headers.py`` and ``fetch_tensorrt_headers.py``. A
pins file (JSON) names the archive (``url``: a ``.zip``, or a gzipped tar such as a crates.io
``.crate``), the folder inside it (``prefix``), the files to take with their sums
(``files``), the environment variable that overrides the destination (``env``) and the
folder under the user's cache where they go otherwise (``cache_subdir``). Standard library
only.
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import os.path as osp
import sys
import tarfile
import urllib.request
import zipfile
from pathlib import Path
from typing import Callable


def load_pins(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def default_dest(pins: dict) -> Path:
    """``$<env>`` or the cache folder (the rule the builds that read the headers follow)."""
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


def _read_members(data: bytes, names: list[str], url: str) -> dict[str, bytes]:
    """The archive members ``names`` (a zip, or a gzipped tar)."""
    out = {}
    if data[:2] == b'PK':
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            for member in names:
                try:
                    out[member] = zf.read(member)
                except KeyError as err:
                    raise RuntimeError(f'{url} has no {member}') from err
        return out
    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode='r:*') as tf:
            for member in names:
                try:
                    f = tf.extractfile(member)
                except KeyError:
                    f = None
                if f is None:
                    raise RuntimeError(f'{url} has no {member}')
                out[member] = f.read()
    except tarfile.TarError as err:
        raise RuntimeError(f'{url} is neither a zip nor a tar archive: {err}') from err
    return out


def fetch(dest: Path, pins: dict, pins_path: str = 'the pins file',
          timeout: float = 120.0) -> Path:
    """Download the archive, check and extract the pinned files into ``dest``.

    Raises:
        RuntimeError: the download failed or a file's sum differs from the pin.
    """
    url = pins['url']
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            data = resp.read()
    except OSError as err:
        raise RuntimeError(f'could not download {url}: {err} (the registry must be reachable; '
                           f'or put the files into the folder by hand, see {pins_path})') from err
    members = {name: pins['prefix'] + name for name in pins['files']}
    blobs = _read_members(data, list(members.values()), url)
    contents = {}
    for name, digest in pins['files'].items():
        blob = blobs[members[name]]
        if sha256(blob) != digest:
            raise RuntimeError(f'{members[name]} from {url} has sha256 {sha256(blob)}, pinned '
                               f'{digest} ({pins_path}): refusing it')
        contents[name] = blob
    dest.mkdir(parents=True, exist_ok=True)
    for name, blob in contents.items():
        tmp = dest / f'.{name}.tmp'
        tmp.write_bytes(blob)
        tmp.replace(dest / name)
    return dest


def main(argv: list[str] | None, *, tool: str, pins_path: Path, what: str,
         describe: Callable[[dict], str] = lambda pins: '') -> int:
    """The command line of a fetch tool: ``[--dest DIR] [--check]``."""
    pins = load_pins(pins_path)
    p = argparse.ArgumentParser(description=f'Fetch {what} from {pins["url"]} (pinned sha256)')
    p.add_argument('--dest', default=None,
                   help=f'target folder (default: ${pins["env"]} or {default_dest(pins)})')
    p.add_argument('--check', action='store_true',
                   help='only check whether the files are there (exit 0) or not (exit 1)')
    p.add_argument('--print-dir', action='store_true',
                   help='print only the folder on stdout (the messages go to stderr), for '
                        'build scripts')
    args = p.parse_args(argv)
    dest = Path(args.dest) if args.dest else default_dest(pins)
    extra = describe(pins)
    extra = f' ({extra})' if extra else ''
    say = sys.stderr if args.print_dir else sys.stdout
    if present(dest, pins):
        print(f'[{tool}] {dest}: present{extra}', file=say)
    elif args.check:
        print(f'[{tool}] {dest}: missing', file=sys.stderr)
        return 1
    else:
        try:
            fetch(dest, pins, str(pins_path))
        except RuntimeError as err:
            print(f'[{tool}] FAILED: {err}', file=sys.stderr)
            return 1
        print(f'[{tool}] {dest}: fetched from {pins["url"]} (sha256 checked){extra}', file=say)
    if args.print_dir:
        print(dest)
    return 0
