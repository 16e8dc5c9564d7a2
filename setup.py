"""Build of the GaussianLSS plugin and its op package with the `gaussianlss_ops._C` extension.

The op's sources stay in the repository's `ops/` folder; they install as the top-level package
`gaussianlss_ops` (`package_dir`), so the distribution claims no generic name such as `ops`
(an unrelated PyPI package). In a source checkout the root's `gaussianlss_ops.py` maps the
same name onto `ops/` (not installed).

The extension always gets the C++ CPU kernel. It also gets the CUDA kernels when
``FORCE_CUDA=1``, or when torch was built with CUDA and a CUDA toolkit is found
(``CUDA_HOME``); ``FORCE_CUDA=0`` builds CPU-only whatever is installed. GPU
architectures come from ``TORCH_CUDA_ARCH_LIST`` (torch's own handling); when it is
unset and no GPU is visible, we build for sm_70 through sm_90 plus PTX for newer cards
(sm_75 upwards with nvcc 13, which dropped Volta).

When ONNX Runtime's C API header is present (``tools/deployment/fetch_onnxruntime_headers.py``
puts it into a cache folder, ``tools/bootstrap.sh`` runs it; ``GLSS_ORT_INCLUDE`` overrides the
folder), a second library is built: ``gaussianlss_ops._onnxruntime``, the op as an ONNX Runtime
custom op (``ops/csrc/onnxruntime/``, docs/deployment.md). Without the header it is skipped,
with a message saying how to get it.

Torch must be importable at build time, so install with
``pip install --no-build-isolation -e .`` into an environment that already has the pinned
torch (``tools/bootstrap.sh`` does this).
"""
import glob
import json
import os
import os.path as osp

from setuptools import find_namespace_packages, setup

ROOT = osp.dirname(osp.abspath(__file__))
CSRC = osp.join('ops', 'csrc')
ORT_PINS = osp.join(CSRC, 'onnxruntime', 'c_api_header.json')
DEFAULT_CUDA_ARCHS = '7.5;8.0;8.6;8.9;9.0+PTX'
VOLTA_ARCH = '7.0'  # supported by nvcc up to 12.x


def _sources(*patterns):
    found = []
    for pattern in patterns:
        found += sorted(glob.glob(osp.join(CSRC, pattern)))
    return found


def _want_cuda(torch, cuda_home):
    force = os.environ.get('FORCE_CUDA')
    if force is not None:
        return force == '1'
    return torch.version.cuda is not None and cuda_home is not None


def _nvcc_major(cuda_home):
    import re
    import subprocess
    try:
        out = subprocess.run([osp.join(cuda_home, 'bin', 'nvcc'), '--version'],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    found = re.search(r'release (\d+)\.', out)
    return int(found.group(1)) if found else None


def ort_include_dir():
    """The folder with ONNX Runtime's C API header, or None (the fetch script's rule)."""
    with open(osp.join(ROOT, ORT_PINS)) as f:
        pins = json.load(f)
    folder = os.environ.get(pins['env'])
    if not folder:
        cache = os.environ.get('XDG_CACHE_HOME') or osp.join(osp.expanduser('~'), '.cache')
        folder = osp.join(cache, pins['cache_subdir'])
    if all(osp.isfile(osp.join(folder, name)) for name in pins['files']):
        return folder
    return None


def make_ort_extension(torch, extension):
    """The ONNX Runtime custom-op library, or None (and why) without the header."""
    include = ort_include_dir()
    if include is None:
        print('[gaussianlss setup] ONNX Runtime custom-op library: skipped, no '
              'onnxruntime_c_api.h (fetch it with `python tools/deployment/'
              'fetch_onnxruntime_headers.py`, then build again; docs/deployment.md)')
        return None
    torch_lib = osp.join(osp.dirname(torch.__file__), 'lib')
    print(f'[gaussianlss setup] ONNX Runtime custom-op library: yes (header: {include})')
    return extension(
        name='gaussianlss_ops._onnxruntime',
        sources=_sources('onnxruntime/*.cpp'),
        include_dirs=[osp.join(ROOT, CSRC), include],
        extra_compile_args={'cxx': ['-O2', '-fvisibility=hidden']},
        # libtorch from the torch it was built against, also when torch is not imported yet
        runtime_library_dirs=[torch_lib],
    )


def make_extensions():
    import torch
    from torch.utils.cpp_extension import CUDA_HOME, CppExtension, CUDAExtension

    sources = _sources('*.cpp', 'cpu/*.cpp', 'autograd/*.cpp', 'autocast/*.cpp', 'meta/*.cpp')
    # -ffp-contract=off: the CPU kernel evaluates alpha in the forward, in the backward and
    # as the PyTorch reference does, so the 1/255 cut and T < 1e-4 stop decisions agree.
    # -fno-math-errno: sqrt becomes one instruction (vectorisable); no result changes.
    extra_compile_args = {'cxx': ['-O3', '-fopenmp', '-ffp-contract=off', '-fno-math-errno']}
    define_macros = []
    with_cuda = _want_cuda(torch, CUDA_HOME)
    if with_cuda:
        sources += _sources('cuda/*.cpp', 'cuda/*.cu')
        define_macros.append(('WITH_CUDA', None))
        extra_compile_args['nvcc'] = ['-O3', '--use_fast_math'] + \
            os.environ.get('NVCC_FLAGS', '').split()
        if not os.environ.get('TORCH_CUDA_ARCH_LIST') and not torch.cuda.is_available():
            major = _nvcc_major(CUDA_HOME)
            archs = DEFAULT_CUDA_ARCHS if major is not None and major >= 13 \
                else f'{VOLTA_ARCH};{DEFAULT_CUDA_ARCHS}'
            os.environ['TORCH_CUDA_ARCH_LIST'] = archs
        extension = CUDAExtension
    else:
        extension = CppExtension
    print(f'[gaussianlss setup] torch {torch.__version__}, CUDA kernels: '
          f'{"yes" if with_cuda else "no"}, CUDA_HOME={CUDA_HOME}, '
          f'TORCH_CUDA_ARCH_LIST={os.environ.get("TORCH_CUDA_ARCH_LIST")}, '
          f'{len(sources)} sources')
    extensions = [
        extension(
            name='gaussianlss_ops._C',  # built into ops/ (package_dir below)
            sources=sources,
            include_dirs=[osp.join(ROOT, CSRC)],
            define_macros=define_macros,
            extra_compile_args=extra_compile_args,
            extra_link_args=['-fopenmp'],
        )
    ]
    ort = make_ort_extension(torch, CppExtension)
    return extensions + ([ort] if ort is not None else [])


def main():
    from torch.utils.cpp_extension import BuildExtension
    setup(
        packages=['gaussianlss_ops'] + find_namespace_packages(
            include=['projects.GaussianLSS.gaussianlss', 'projects.GaussianLSS.gaussianlss.*',
                     'projects.GaussianLSS.gaussianlss_tools',
                     'projects.GaussianLSS.gaussianlss_tools.*',
                     'projects.GaussianLSS.nuscenes_synthetic']),
        package_dir={'gaussianlss_ops': 'ops'},
        ext_modules=make_extensions(),
        cmdclass={'build_ext': BuildExtension.with_options(use_ninja=True)},
    )


if __name__ == '__main__':
    main()
