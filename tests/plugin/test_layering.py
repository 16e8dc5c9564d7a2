"""The plugin's import layering, read from the sources (ast, every import including those inside
functions): the geometry package at the bottom imports nothing of the plugin, the typed batch
data do not import the view transformers, the detectors do not import the data pipeline, and the
repository's Python defines the camera projection once per array type and the depth moments
once."""
from __future__ import annotations

import ast
import os
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PACKAGE = 'projects.GaussianLSS.gaussianlss'
PLUGIN = REPO / 'projects' / 'GaussianLSS' / 'gaussianlss'
#: what the geometry package may import besides the standard library and itself
GEOMETRY_THIRD_PARTY = {'numpy', 'torch', 'mmdet3d'}
#: folders of the repository whose Python is not the project's code (or is its tests)
NOT_SOURCE = {'tests', '.venv', 'build', '.cache', 'work_dirs', 'data', '.git', 'shared'}


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix('')
    parts = rel.parts[:-1] if rel.name == '__init__' else rel.parts
    return '.'.join(parts)


def imported_modules(path: Path) -> list[str]:
    """Absolute names of every module ``path`` imports (``from X import y`` gives ``X`` and
    ``X.y``: ``y`` may be a submodule); relative imports resolved against the file's package."""
    tree = ast.parse(path.read_text(), str(path))
    name = _module_name(path)
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[:len(base) - (node.level - 1)]
                mod = '.'.join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            out.append(mod)
            out += [f'{mod}.{a.name}' for a in node.names]
    return out


def _sources(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob('*.py') if '__pycache__' not in p.parts)


def _repository_sources() -> list[Path]:
    out = []
    for root, dirs, files in os.walk(REPO):
        dirs[:] = sorted(d for d in dirs if d not in NOT_SOURCE and d != '__pycache__')
        out += [Path(root) / f for f in sorted(files) if f.endswith('.py')]
    return out


def _within(mod: str, package: str) -> bool:
    return mod == package or mod.startswith(package + '.')


def test_the_import_parser_resolves_relative_and_lazy_imports():
    """The checks below rely on it: relative imports resolve, imports inside functions count."""
    found = imported_modules(PLUGIN / 'view_transforms' / 'gaussian_lss.py')
    assert f'{PACKAGE}.geometry' in found and f'{PACKAGE}.structures' in found
    assert f'{PACKAGE}.view_transforms.common' in found
    lazy = imported_modules(PLUGIN / 'visualization' / 'figures.py')
    assert f'{PACKAGE}.geometry.box_bev_corners' in lazy


def test_the_geometry_package_imports_nothing_of_the_plugin():
    geometry = PLUGIN / 'geometry'
    files = _sources(geometry)
    assert {p.name for p in files} >= {'__init__.py', 'bev.py', 'camera.py', 'depth.py'}
    bad = []
    for path in files:
        for mod in imported_modules(path):
            top = mod.split('.')[0]
            if _within(mod, f'{PACKAGE}.geometry') or top in sys.stdlib_module_names or \
                    top in GEOMETRY_THIRD_PARTY:
                continue
            bad.append(f'{path.relative_to(REPO)}: {mod}')
    assert not bad, bad


def test_structures_do_not_import_the_view_transformers():
    found = imported_modules(PLUGIN / 'structures.py')
    assert f'{PACKAGE}.geometry' in found  # what it needs of the camera model comes from there
    upward = [m for m in found if _within(m, f'{PACKAGE}.view_transforms')]
    assert not upward, upward


def test_the_detectors_do_not_import_the_data_pipeline():
    bad = [f'{p.relative_to(REPO)}: {m}' for p in _sources(PLUGIN / 'detectors')
           for m in imported_modules(p) if _within(m, f'{PACKAGE}.datasets')]
    assert not bad, bad


def test_one_projection_per_array_type_and_one_depth_moments_in_the_repository():
    """Every function of the repository's Python (tests aside) whose name speaks of projecting
    points or of moments: the torch projection and its numpy twin, the torch depth moments
    and their numpy twin, each defined once, in the geometry package."""
    wanted = re.compile(r'project_points|moments')
    found: dict[str, list[str]] = {}
    for path in _repository_sources():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and \
                    wanted.search(node.name):
                found.setdefault(node.name, []).append(str(path.relative_to(REPO)))
    geometry = 'projects/GaussianLSS/gaussianlss/geometry'
    assert found == {
        'project_points': [f'{geometry}/camera.py'],
        'project_points_np': [f'{geometry}/camera.py'],
        'depth_moments': [f'{geometry}/depth.py'],
        'depth_moments_np': [f'{geometry}/depth.py'],
    }, found
