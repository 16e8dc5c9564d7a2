"""Check that the environment tools/bootstrap.sh installed is whole, not only self-consistent.

Usage::

    .venv/bin/python tools/misc/check_env.py [--lock requirements/stack.lock.txt]
        [--excludes requirements/excludes.txt] [--no-pip-check]

Three checks, each failure one line that names the distribution (and module) and the error:

1. every distribution pinned in the lock is installed, at the pinned version;
2. ``pip check`` reports nothing except the requirements that ``requirements/excludes.txt``
   leaves out of the lock on purpose (``mmdet3d 1.4.0 requires open3d, which is not
   installed.``); any other broken requirement fails;
3. every top-level module of every locked distribution imports (the modules come from the
   distribution's ``top_level.txt``, else from the files of its ``RECORD``), except the modules
   of ``IMPORT_ALLOW_LIST`` below, each with its reason. ``pip check`` only compares metadata;
   this is what notices a wheel that installed but cannot load, such as open3d 0.20.0 without
   the system library libusb-1.0.so.0.

Exit status 0 when everything holds, 1 otherwise. The imports run in this process, in the
lock's order; a crash in compiled code prints the importing module's traceback (faulthandler).
"""
from __future__ import annotations

import argparse
import faulthandler
import importlib
import importlib.metadata as metadata
import re
import subprocess
import sys
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# Top-level modules of locked distributions that are not imported, with the reason. A module
# belongs here only when importing it legitimately needs something the stack does not provide
# on purpose (a GPU, a display, an optional extra) or when it is not meant to be imported at all;
# a module that fails for any other reason is a broken install and must fail the check. (No
# locked module needs a GPU or a display to import: torch, triton, mmcv and matplotlib load on a
# headless CPU machine.)
IMPORT_ALLOW_LIST: dict[str, str] = {
    # setuptools' own shim, only meant to be loaded by its .pth file at interpreter start:
    # importing it again afterwards replaces `distutils` under modules that already use it.
    '_distutils_hack': 'setuptools start-up shim, loaded by distutils-precedence.pth',
    # black (lyft-dataset-sdk's dependency) ships its HTTP server module whatever the extras;
    # it needs black's [d] extra (aiohttp), which nothing here uses.
    'blackd': "black's HTTP server, needs the black[d] extra (aiohttp)",
    # nuscenes-devkit 1.2.0's top_level.txt names a `tutorials` package its wheel does not
    # contain (the notebooks stay in the source repository).
    'tutorials': 'listed in nuscenes-devkit 1.2.0 top_level.txt, not in its wheel',
}

_PIN = re.compile(r'^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)')
_MISSING = re.compile(r'^(\S+) (\S+) requires (\S+), which is not installed\.$')


def normalize(name: str) -> str:
    """PEP 503 form of a distribution name (``Shapely`` -> ``shapely``, ``a_b.c`` -> ``a-b-c``)."""
    return re.sub(r'[-_.]+', '-', name).lower()


def read_lock(path: Path) -> dict[str, str]:
    """``{normalized name: version}`` of every ``name==version`` line of a uv/pip lock."""
    pins = {}
    for line in path.read_text().splitlines():
        match = _PIN.match(line)
        if match:
            pins[normalize(match.group(1))] = match.group(2)
    return pins


def read_excludes(path: Path) -> set[str]:
    """The normalized names listed in a requirements file of exclusions (comments ignored)."""
    if not path.is_file():
        return set()
    names = set()
    for line in path.read_text().splitlines():
        line = line.split('#', 1)[0].strip()
        if line:
            names.add(normalize(re.split(r'[\s;<>=!~\[]', line, maxsplit=1)[0]))
    return names


def version_problems(pins: dict[str, str]) -> list[str]:
    """One line per locked distribution that is missing or installed at another version."""
    problems = []
    for name, version in pins.items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            problems.append(f'{name}: locked at {version} but not installed')
            continue
        if installed != version:
            problems.append(f'{name}: locked at {version} but {installed} is installed')
    return problems


def pip_check_problems(output: str, excluded: set[str]) -> list[str]:
    """The lines of ``pip check`` output that are real problems: everything except "X requires
    Y, which is not installed." for a Y that the exclusions leave out on purpose."""
    problems = []
    for line in output.splitlines():
        line = line.strip()
        if not line or line == 'No broken requirements found.':
            continue
        match = _MISSING.match(line)
        if match and normalize(match.group(3)) in excluded:
            continue
        problems.append(f'pip check: {line}')
    return problems


def run_pip_check(excluded: set[str]) -> list[str]:
    done = subprocess.run([sys.executable, '-m', 'pip', 'check', '--disable-pip-version-check'],
                          capture_output=True, text=True)
    problems = pip_check_problems(done.stdout + done.stderr, excluded)
    if done.returncode != 0 and not problems and 'which is not installed' not in done.stdout:
        problems.append(f'pip check failed (exit {done.returncode}): '
                        f'{(done.stdout + done.stderr).strip()}')
    return problems


def top_level_modules(dist: metadata.Distribution) -> list[str]:
    """The importable top-level names a distribution installs: its ``top_level.txt`` when it
    has one, otherwise the first component of the Python files and extension modules of its
    RECORD (files outside site-packages, ``*.dist-info``, ``*.data`` and ``bin/`` skipped)."""
    declared = dist.read_text('top_level.txt')
    if declared is not None:
        names = {n.strip().replace('/', '.').split('.')[0] for n in declared.splitlines()}
    else:
        names = set()
        for file in dist.files or ():
            parts = file.parts
            if not parts or parts[0] in ('..', '__pycache__') or parts[0].endswith(
                    ('.dist-info', '.data', '.egg-info', '.pth')):
                continue
            if len(parts) > 1 and file.suffix in ('.py', '.so', '.pyd'):
                names.add(parts[0])
            elif len(parts) == 1 and file.suffix in ('.py', '.so', '.pyd'):
                names.add(parts[0].split('.')[0])
    return sorted(n for n in names if n.isidentifier() and not n.startswith('__editable__'))


def import_problems(pins: dict[str, str],
                    allow: dict[str, str] | None = None) -> tuple[list[str], int]:
    """Import every top-level module of every locked distribution that is installed.

    Returns one line per module that does not import, ``<dist> <version>: import <module>:
    <ErrorType>: <message>``, and the number of modules imported."""
    allow = IMPORT_ALLOW_LIST if allow is None else allow
    problems, imported = [], 0
    for name in pins:
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue  # version_problems reports it
        for module in top_level_modules(dist):
            if module in allow:
                continue
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter('ignore')
                    importlib.import_module(module)
            # BaseException: a module that calls sys.exit() on import is reported, not obeyed
            except BaseException as err:  # noqa: B902
                if isinstance(err, KeyboardInterrupt):
                    raise
                message = str(err).strip().splitlines()[0] if str(err).strip() else ''
                problems.append(f'{name} {dist.version}: import {module}: '
                                f'{type(err).__name__}: {message}')
            else:
                imported += 1
    return problems, imported


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--lock', type=Path, default=REPO / 'requirements' / 'stack.lock.txt')
    parser.add_argument('--excludes', type=Path, default=REPO / 'requirements' / 'excludes.txt',
                        help='packages left out of the lock on purpose (accepted as missing '
                        'in pip check)')
    parser.add_argument('--no-pip-check', action='store_true', help='skip the pip check step')
    args = parser.parse_args(argv)
    if not args.lock.is_file():
        parser.error(f'lock file not found: {args.lock}')
    faulthandler.enable()
    pins = read_lock(args.lock)
    excluded = read_excludes(args.excludes)
    problems = version_problems(pins)
    if not args.no_pip_check:
        problems += run_pip_check(excluded)
    failed_imports, imported = import_problems(pins)
    problems += failed_imports
    if problems:
        print(f'check_env: {len(problems)} problem(s) with the environment of {args.lock}:',
              file=sys.stderr)
        for line in problems:
            print(f'  {line}', file=sys.stderr)
        return 1
    left_out = (f' (left out of the lock by {args.excludes.name}: {", ".join(sorted(excluded))})'
                if excluded else '')
    print(f'check_env: {len(pins)} locked distributions installed at their versions, '
          f'{imported} top-level modules import, pip check clean{left_out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
