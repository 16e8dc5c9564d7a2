"""Builds of the CUDA emulation (tests/ops/cuda_emulation/README.md) for the test suite.

- :func:`load_emulated_ops` compiles the exact ``ops/csrc/cuda/*.cu`` sources with the host C++
  compiler, with the emulation's ``include/`` (stand-ins for ``<cuda_runtime.h>`` and CUB) first
  on the include path, together with the torch side of the CUDA build, into a test library
  registering ``torch.ops.gaussian_lss_emulated.*`` (CPU tensors), and loads it.
- :func:`build_tsan_driver` compiles the same sources and ``tsan_driver.cpp`` (no torch) with
  ``-fsanitize=thread`` into an executable: the race check.
- :func:`build_tensorrt_harness` compiles them with the TensorRT plugin (``ops/csrc/tensorrt/``)
  and ``tests/deployment/tensorrt_plugin_harness.cpp`` against TensorRT's headers: the
  plugin's test (``tests/deployment/test_tensorrt_plugin.py``).

The production sources know nothing of the emulation: no macro of this build is tested there.
Both cache their output under ``build/cuda_emulation/`` (git-ignored); ninja / the stamp file
rebuild only what changed. From the repository root, the race check by hand:

    .venv/bin/python tests/ops/cuda_emulation_build.py race-check
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CSRC = REPO / 'ops' / 'csrc'
EMULATION = Path(__file__).resolve().parent / 'cuda_emulation'
SHIMS = EMULATION / 'include'  # cuda_runtime.h, cuda_runtime_api.h, cub/device/*.cuh
BUILD = REPO / 'build' / 'cuda_emulation'
KERNEL_SOURCES = [EMULATION / f'emulated_{k}.cpp' for k in ('binning', 'forward', 'backward')]
RUNTIME_SOURCE = EMULATION / 'cuda_emulation.cpp'
# The stand-ins come first, so `#include <cuda_runtime.h>` and the CUB includes of the CUDA
# sources find them. Host arithmetic must not be contracted into FMAs (the kernels' _rn
# intrinsics are never fused on the GPU either); -O2 keeps the build at about a minute on two
# cores.
COMMON_FLAGS = ['-std=c++17', f'-I{SHIMS}', f'-I{CSRC}', '-ffp-contract=off',
                '-Wno-unknown-pragmas']
LIBRARY_NAME = 'glss_cuda_emulation'


def compiler() -> str | None:
    """The C++ compiler torch's extension builder would use (None when there is none)."""
    return shutil.which(os.environ.get('CXX', 'c++')) or shutil.which('g++')


def load_emulated_ops(verbose: bool = False) -> str:
    """Builds (when stale) and loads the emulation library; returns its path."""
    from torch.utils import cpp_extension

    BUILD.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault('MAX_JOBS', '2')
    cpp_extension.load(
        name=LIBRARY_NAME,
        sources=[str(EMULATION / 'emulated_binding.cpp'), str(RUNTIME_SOURCE)]
        + [str(s) for s in KERNEL_SOURCES],
        # Hidden symbols: with a CUDA build of gaussianlss_ops._C in the same process, the emulated
        # gaussian_lss::cuda::rasterize_* must not bind to the real launchers (or vice versa).
        extra_cflags=['-O2', '-fvisibility=hidden'] + COMMON_FLAGS,
        build_directory=str(BUILD),
        is_python_module=False,
        verbose=verbose)
    return str(BUILD / f'{LIBRARY_NAME}.so')


def _sources_digest(paths) -> str:
    h = hashlib.sha256()
    for p in sorted(set(paths)):
        h.update(str(p).encode())
        h.update(Path(p).read_bytes())
    return h.hexdigest()


def _build_executable(name: str, driver_sources: list[Path], flags: list[str],
                      link_flags: list[str], extra_headers: list[Path] = ()) -> Path:
    """Builds (when stale) ``build/cuda_emulation/<name>/<name>``: the driver sources, the
    emulated runtime and the three kernel sources, no torch."""
    cxx = compiler()
    if cxx is None:
        raise RuntimeError('no C++ compiler found (set CXX)')
    out_dir = BUILD / name
    out_dir.mkdir(parents=True, exist_ok=True)
    # pytest-xdist workers may build the same executable at once: one builds, the others wait
    with open(out_dir / 'lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _build_locked(name, out_dir, driver_sources, flags, link_flags, extra_headers,
                             cxx)


def _build_locked(name, out_dir, driver_sources, flags, link_flags, extra_headers, cxx):
    exe = out_dir / name
    stamp = out_dir / 'stamp'
    headers = list(CSRC.rglob('*.h')) + list(CSRC.glob('cuda/*.cuh')) + \
        list(CSRC.glob('cuda/*.cu')) + list(EMULATION.glob('*.h')) + \
        list(SHIMS.rglob('*.h')) + list(SHIMS.rglob('*.cuh')) + list(extra_headers)
    sources = list(driver_sources) + [RUNTIME_SOURCE] + KERNEL_SOURCES
    digest = _sources_digest(headers + sources) + ' '.join([cxx] + flags + link_flags)
    if exe.is_file() and stamp.is_file() and stamp.read_text() == digest:
        return exe

    def compile_one(src: Path) -> Path:
        obj = out_dir / (src.stem + '.o')
        subprocess.run([cxx, *flags, '-c', str(src), '-o', str(obj)], check=True,
                       capture_output=True, text=True)
        return obj

    try:
        with ThreadPoolExecutor(max_workers=2) as pool:
            objects = list(pool.map(compile_one, sources))
        subprocess.run([cxx, *link_flags, *map(str, objects), '-o', str(exe), '-lpthread'],
                       check=True, capture_output=True, text=True)
    except subprocess.CalledProcessError as exc:
        raise RuntimeError(f'building {name} failed: {" ".join(exc.cmd)}\n'
                           f'{exc.stdout}{exc.stderr}') from exc
    stamp.write_text(digest)
    return exe


def build_tsan_driver() -> Path:
    """Builds (when stale) the ThreadSanitizer driver; returns the executable's path."""
    return _build_executable('tsan_driver', [EMULATION / 'tsan_driver.cpp'],
                             COMMON_FLAGS + ['-O1', '-g1', '-fsanitize=thread'],
                             ['-fsanitize=thread'])


def build_tensorrt_harness(tensorrt_include: Path) -> Path:
    """Builds (when stale) tests/deployment/tensorrt_plugin_harness.cpp with the TensorRT
    plugin (ops/csrc/tensorrt/*.cpp) against TensorRT's headers in ``tensorrt_include``."""
    include = Path(tensorrt_include)
    harness = REPO / 'tests' / 'deployment' / 'tensorrt_plugin_harness.cpp'
    plugin = sorted((CSRC / 'tensorrt').glob('*.cpp'))
    return _build_executable('tensorrt_plugin_harness', [harness, *plugin],
                             COMMON_FLAGS + ['-O1', '-isystem', str(include)], [],
                             sorted(include.glob('*.h')))


def run_tsan_driver(mode: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """Runs the driver in ``mode``; TSan reports make it exit non-zero (exitcode=66)."""
    env = dict(os.environ, TSAN_OPTIONS='halt_on_error=0 exitcode=66 report_signal_unsafe=0')
    return subprocess.run([str(build_tsan_driver()), mode], capture_output=True, text=True,
                          timeout=timeout, env=env)


def main(argv: list[str]) -> int:
    if argv[1:] == ['build']:
        print(load_emulated_ops(verbose=True))
        return 0
    if argv[1:] == ['race-check']:
        rc = 0
        for mode in ('selftest-race', 'kernels'):
            res = run_tsan_driver(mode)
            print(f'--- tsan_driver {mode}: exit {res.returncode}')
            print(res.stdout + res.stderr)
            expected_race = mode == 'selftest-race'
            if ('ThreadSanitizer' in res.stderr) != expected_race:
                rc = 1
        print('race check:', 'ok' if rc == 0 else 'FAILED')
        return rc
    print(f'usage: {argv[0]} build | race-check', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main(sys.argv))
