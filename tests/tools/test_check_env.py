"""tools/misc/check_env.py, the bootstrap's last step: locked versions installed, pip check clean
less requirements/excludes.txt, and every locked distribution's top-level modules import."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CHECK_ENV = REPO / 'tools' / 'misc' / 'check_env.py'


def _fake_dist(site: Path, name: str, version: str, module: str, body: str,
               top_level: bool = True) -> None:
    """An installed distribution `name` whose one module `module` runs `body` on import."""
    (site / module).mkdir()
    (site / module / '__init__.py').write_text(body)
    info = site / f'{name.replace("-", "_")}-{version}.dist-info'
    info.mkdir()
    (info / 'METADATA').write_text(f'Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n')
    record = [f'{module}/__init__.py,,', f'{info.name}/METADATA,,', f'{info.name}/RECORD,,']
    if top_level:
        (info / 'top_level.txt').write_text(f'{module}\n')
        record.append(f'{info.name}/top_level.txt,,')
    (info / 'RECORD').write_text('\n'.join(record) + '\n')


def _run(site: Path, lock: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(site))
    return subprocess.run([sys.executable, str(CHECK_ENV), '--lock', str(lock), '--no-pip-check'],
                          capture_output=True, text=True, env=env, timeout=120)


def test_a_locked_package_that_does_not_import_is_named_with_its_error(tmp_path):
    site = tmp_path / 'site'
    site.mkdir()
    _fake_dist(site, 'glss-fake-broken', '1.0', 'glss_fake_broken',
               "raise ImportError('libglssfake.so.1: cannot open shared object file')\n")
    # no top_level.txt: the module is found from the RECORD
    _fake_dist(site, 'glss-fake-ok', '2.0', 'glss_fake_ok', 'VALUE = 1\n', top_level=False)
    lock = tmp_path / 'lock.txt'
    lock.write_text('# uv header\nglss-fake-broken==1.0\n    # via -r in\nglss_fake.ok==2.0\n')

    done = _run(site, lock)

    assert done.returncode == 1, done.stdout + done.stderr
    assert ('glss-fake-broken 1.0: import glss_fake_broken: ImportError: libglssfake.so.1: '
            'cannot open shared object file') in done.stderr
    assert 'glss-fake-ok' not in done.stderr
    assert '1 problem(s)' in done.stderr


def test_missing_and_wrong_versions_are_reported_and_a_clean_lock_passes(tmp_path):
    site = tmp_path / 'site'
    site.mkdir()
    _fake_dist(site, 'glss-fake-ok', '2.0', 'glss_fake_ok', 'VALUE = 1\n')
    lock = tmp_path / 'lock.txt'
    lock.write_text('glss-fake-ok==2.1\nglss-fake-absent==0.1\n')
    done = _run(site, lock)
    assert done.returncode == 1
    assert 'glss-fake-ok: locked at 2.1 but 2.0 is installed' in done.stderr
    assert 'glss-fake-absent: locked at 0.1 but not installed' in done.stderr

    lock.write_text('glss-fake-ok==2.0\n')
    done = _run(site, lock)
    assert done.returncode == 0, done.stderr
    assert '1 locked distributions installed at their versions, 1 top-level modules import' \
        in done.stdout


def test_pip_check_accepts_only_the_excluded_missing_requirements():
    from tools.misc import check_env
    out = ('mmdet3d 1.4.0 requires open3d, which is not installed.\n'
           'mmdet3d 1.4.0 requires trimesh, which is not installed.\n'
           'nuscenes-devkit 1.2.0 has requirement numpy<2, but you have numpy 2.0.0.\n')
    assert check_env.pip_check_problems(out, {'open3d'}) == [
        'pip check: mmdet3d 1.4.0 requires trimesh, which is not installed.',
        'pip check: nuscenes-devkit 1.2.0 has requirement numpy<2, but you have numpy 2.0.0.']
    assert check_env.pip_check_problems('No broken requirements found.\n', set()) == []
    assert check_env.pip_check_problems(out.splitlines()[0], set()) == [
        'pip check: mmdet3d 1.4.0 requires open3d, which is not installed.']


def test_the_repository_excludes_open3d_and_the_lock_has_no_open3d():
    from tools.misc import check_env
    assert check_env.read_excludes(REPO / 'requirements' / 'excludes.txt') == {'open3d'}
    lock = REPO / 'requirements' / 'stack.lock.txt'
    pins = check_env.read_lock(lock)
    assert 'open3d' not in pins and pins['mmdet3d'] == '1.4.0'
    assert '--excludes requirements/excludes.txt' in lock.read_text().splitlines()[1]


def test_allow_listed_modules_are_skipped(tmp_path, monkeypatch):
    from tools.misc import check_env
    site = tmp_path / 'site'
    site.mkdir()
    _fake_dist(site, 'glss-fake-gpu', '1.0', 'glss_fake_gpu', "raise RuntimeError('no GPU')\n")
    monkeypatch.syspath_prepend(str(site))
    pins = {'glss-fake-gpu': '1.0'}
    problems, imported = check_env.import_problems(pins, allow={})
    assert problems == ['glss-fake-gpu 1.0: import glss_fake_gpu: RuntimeError: no GPU']
    assert check_env.import_problems(pins, allow={'glss_fake_gpu': 'needs a GPU'}) == ([], 0)
