"""Every shell command of README.md and docs/*.md, run here on the tiny synthetic set or
checked as far as it can be without what its ``# needs:`` mark names.

The rules (where commands are, what a mark is, which substitutions the runs make) are in
``tests/docs/doc_commands.py``. A command added to the docs is picked up by these tests
without editing them: it runs, or it has to be marked.
"""
from __future__ import annotations

import argparse
import importlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from unittest import mock

import doc_commands as dc
import pytest

REPO = dc.REPO
COMMANDS = dc.all_commands()
FENCED = [c for c in COMMANDS if not c.inline]


def _norm(text: str) -> str:
    return ' '.join(text.split())


FENCED_TEXTS = {_norm(c.text) for c in FENCED}


def kind(cmd: dc.DocCommand) -> str:
    if cmd.needs:
        return 'marked'
    if cmd.is_usage:
        return 'usage'
    if cmd.inline and _norm(cmd.text) in FENCED_TEXTS:
        return 'duplicate'  # the fenced copy is run or checked
    return 'run'


def _groups() -> list[list[dc.DocCommand]]:
    """Commands that run, by block (in order: later ones read what earlier ones wrote)."""
    groups: dict = {}
    for c in COMMANDS:
        if kind(c) == 'run':
            groups.setdefault(c.id if c.inline else (c.doc, c.block), []).append(c)
    return list(groups.values())


RUN_GROUPS = _groups()
RUNNABLE_PROGRAMS = ('tools/', '-m pytest', 'setup.py')


def _ids(cmds):
    return [c.id for c in cmds]


# --- what the docs hold ----------------------------------------------------------------------

def test_the_docs_commands_are_found():
    assert len(COMMANDS) > 60, [c.id for c in COMMANDS]
    readme = [_norm(c.text) for c in FENCED if c.doc == 'README.md']
    # the README's two main commands, and CI's (.ci/run calls the README's test command)
    assert 'bash tools/quickstart.sh' in readme and 'bash tools/run_tests.sh' in readme
    assert 'bash tools/run_tests.sh' in (REPO / '.ci' / 'run').read_text()
    assert all(kind(c) == 'run' for c in FENCED if c.doc == 'README.md' and c.line < 20)


def test_no_command_sits_in_a_fence_that_is_not_checked():
    found = [line for doc in dc.DOCS
             for line in dc.commands_in_untagged_fences(doc, (REPO / doc).read_text())]
    assert not found, 'put these in ```bash fences: ' + '\n'.join(found)


def test_marks_name_known_needs():
    for c in COMMANDS:
        unknown = [n for n in c.needs if n not in dc.NEEDS and n.rstrip('s') not in dc.NEEDS]
        assert not unknown, f'{c.id}: unknown need(s) {unknown}; known: {sorted(dc.NEEDS)}'


def test_every_unmarked_command_is_one_the_suite_can_run():
    for group in RUN_GROUPS:
        for c in group:
            prog, _ = dc.program(dc.split_env(c.words)[1])
            assert prog.startswith(RUNNABLE_PROGRAMS), (
                f'{c.id}: `{c.text}` is not a command of this repository; mark what it needs '
                f'(# needs: {", ".join(sorted(dc.NEEDS))})')


def test_the_extraction_rules():
    text = '\n'.join([
        '```bash', '# needs: nuScenes (trainval), GPUs (2 x 4, 24 epochs); prose', 'a.py \\',
        '    --x 1', 'b.py  # needs: network', '', 'c.py', '# other comment', 'd.py', '```',
        'Run `python tools/x.py --y` (needs: root) or `bash tools/z.sh A`.', '```text',
        'python tools/hidden.py', '```'])
    cmds = dc.fenced_commands('d.md', text)
    assert [(c.line, c.text, c.needs) for c in cmds] == [
        (3, 'a.py --x 1', ('nuscenes', 'gpus')), (5, 'b.py', ('network',)),
        (7, 'c.py', ()), (9, 'd.py', ())]
    inline = dc.inline_commands('d.md', text)
    assert [(c.text, c.needs, c.is_usage) for c in inline] == [
        ('python tools/x.py --y', ('root',), False), ('bash tools/z.sh A', (), True)]
    assert dc.commands_in_untagged_fences('d.md', text) == ['d.md:13: python tools/hidden.py']
    assert dc.substitute_lengths('tools/quickstart.sh', ['--epochs', '16']) == [
        '--epochs', '1', '--preset', 'tiny']
    assert dc.substitute_lengths('tools/test.py', ['c.py', 'work_dirs/a/epoch_16.pth']) == [
        'c.py', 'work_dirs/a/epoch_1.pth']


# --- usage lines and marked commands: checked against the tools ------------------------------

class _Captured(Exception):
    pass


def tool_parser(script: str) -> argparse.ArgumentParser:
    """The argument parser a tool builds (its ``parse_args`` or ``main`` stopped at parsing)."""
    module = importlib.import_module(script[:-3].replace('/', '.'))
    seen = {}

    def capture(self, *args, **kwargs):
        seen['parser'] = self
        raise _Captured

    fn = getattr(module, 'parse_args', None) or module.main
    with mock.patch.object(argparse.ArgumentParser, 'parse_args', capture), \
            mock.patch.object(argparse.ArgumentParser, 'parse_known_args', capture):
        try:
            fn([])
        except _Captured:
            pass
    assert 'parser' in seen, f'{script}: no argparse parser found'
    return seen['parser']


def _tool_and_args(cmd: dc.DocCommand) -> tuple[str, list[str], str | None]:
    """(script, arguments, the Python tool they go to or None)."""
    prog, args = dc.program(dc.split_env(cmd.words)[1])
    if prog.endswith('.py'):
        return prog, args, prog
    return prog, args, dc.LAUNCHED_TOOL.get(prog)


def _repo_paths(args: list[str]) -> list[str]:
    return [a for a in args if a.startswith(('configs/', 'tools/')) and not any(
        ch in a for ch in '[]|') and not dc._PLACEHOLDER.match(a)]


def _check_repo_paths(cmd: dc.DocCommand, args: list[str]):
    for a in _repo_paths(args):
        if '*' in a:
            assert list(REPO.glob(a)), f'{cmd.id}: {a} matches no file'
        else:
            assert (REPO / a).exists(), f'{cmd.id}: {a} does not exist'


#: where the torchrun launchers take their process count among the positional arguments
LAUNCHER_COUNT = {'tools/dist_train.sh': 1, 'tools/dist_test.sh': 2}
USAGE = [c for c in COMMANDS if kind(c) == 'usage']
MARKED_TOOLS = [c for c in COMMANDS if kind(c) == 'marked'
                and _tool_and_args(c)[0].startswith('tools/')]


def _check_usage(cmd: dc.DocCommand):
    script, args, tool = _tool_and_args(cmd)
    assert script.startswith('tools/') and (REPO / script).is_file(), f'{cmd.id}: {script}'
    _check_repo_paths(cmd, args)
    options = {w.strip('[]|.,') for w in args if w.strip('[]').startswith('--')}
    if tool is None:
        assert not options, f'{cmd.id}: {script} takes no options'
        return
    assert tool is not None, f'{cmd.id}: {script} takes no options'
    parser = tool_parser(tool)
    known = set(parser._option_string_actions)
    assert options <= known, f'{cmd.id}: {sorted(options - known)} not options of {tool}'
    required = [a.option_strings[0] for a in parser._actions if a.required and a.option_strings]
    missing = [o for o in required if o not in options]
    assert not missing, f'{cmd.id}: the usage line leaves out the required {missing}'


@pytest.mark.parametrize('cmd', USAGE, ids=_ids(USAGE))
def test_usage_line_names_only_options_the_tool_has(cmd):
    _check_usage(cmd)


@pytest.mark.parametrize('cmd', MARKED_TOOLS, ids=_ids(MARKED_TOOLS))
def test_marked_command_parses_and_its_configs_load(cmd):
    """What needs nuScenes, a GPU or a download cannot run here; its arguments, files and
    configs can be checked."""
    from mmengine.config import Config

    if cmd.is_usage:
        return _check_usage(cmd)
    script, args, tool = _tool_and_args(cmd)
    assert (REPO / script).is_file(), f'{cmd.id}: {script} does not exist'
    _check_repo_paths(cmd, args)
    if tool is None:
        return
    # the shell's globbing, relative to the checkout
    args = [x for a in args for x in (
        sorted(str(q.relative_to(REPO)) for q in REPO.glob(a)) if '*' in a else [a])]
    if script in LAUNCHER_COUNT:  # the process count is the launcher's, the rest the tool's
        args = args[:LAUNCHER_COUNT[script]] + args[LAUNCHER_COUNT[script] + 1:]
    configs = [a for a in args if a.startswith('configs/') and a.endswith('.py')]
    ns = tool_parser(tool).parse_args(args)
    if 'mmdetection3d' in cmd.needs:
        return  # its configs inherit from the upstream checkout
    for config in configs:
        cfg = Config.fromfile(str(REPO / config))
        cfg.merge_from_dict(getattr(ns, 'cfg_options', None) or {})
        assert 'model' in cfg, f'{cmd.id}: {config} has no model'


# --- the runs -------------------------------------------------------------------------------

def _workspace(root: Path, tiny_set: Path, group: list[dc.DocCommand]) -> Path:
    """The repository's entries linked into ``root``, with its own data/ and work_dirs/:
    the docs' data roots point at the tiny set unless the group makes them itself; what a
    group builds in place (``setup.py build_ext --inplace``) it builds in a copy."""
    root.mkdir(parents=True)
    builds = any(dc.program(dc.split_env(c.words)[1])[0] == 'setup.py' for c in group)
    copied = {'setup.py', 'setup.cfg', 'pyproject.toml', 'ops'} if builds else set()
    for entry in REPO.iterdir():
        if entry.name in ('.git', '.venv', 'data', 'work_dirs', 'build'):
            continue
        if entry.name in copied:
            if entry.is_dir():
                shutil.copytree(entry, root / entry.name,
                                ignore=shutil.ignore_patterns('*.so', '__pycache__'))
            else:
                shutil.copy2(entry, root / entry.name)
        else:
            (root / entry.name).symlink_to(entry)
    (root / '.venv').symlink_to(Path(sys.prefix))
    (root / 'work_dirs').mkdir()
    (root / 'data').mkdir()
    made, written = set(), set()
    for c in group:
        prog, args = dc.program(dc.split_env(c.words)[1])
        if prog == 'tools/dataset_converters/create_synthetic_nuscenes.py' and '--out-dir' in args:
            made.add(args[args.index('--out-dir') + 1].rstrip('/'))
        if prog == 'tools/dataset_converters/create_data.py' and '--root-path' in args:
            written.add(args[args.index('--root-path') + 1].rstrip('/'))
    for name in ('data/nuscenes_synthetic', 'data/nuscenes_synthetic_tiny'):
        if name in made:
            continue
        if name in written:  # the group rewrites its info files: a copy, not the shared set
            shutil.copytree(tiny_set, root / name, symlinks=True)
        else:
            (root / name).symlink_to(tiny_set)
    return root


def _prepare(cmd: dc.DocCommand, ws: Path) -> tuple[list[str], dict[str, str]]:
    assigned, words = dc.split_env(cmd.words)
    env = dict(os.environ, OMP_NUM_THREADS='1', GLSS_SKIP_CUDA_COMPILE='1')
    env.pop('GLSS_VENV', None)  # the workspace's .venv is this interpreter's
    for key, value in assigned.items():
        env[key] = os.path.expanduser(value.replace('$PWD', str(ws)).replace(
            f'${key}', os.environ.get(key, '')))
    prog, args = dc.program(words)
    if prog == 'setup.py':
        env['FORCE_CUDA'] = '0'  # the doc's CPU-only build: this machine may have no nvcc
    args = dc.substitute_lengths(prog, args)
    if prog.startswith('-m '):
        argv = [sys.executable, '-m', prog[3:], *args]
    elif prog.endswith('.sh'):
        argv = ['bash', prog, *args]
    else:
        argv = [sys.executable, prog, *args]
    return argv, env


def _work_dir_written(cmd: dc.DocCommand) -> str | None:
    """The work dir a training command of the docs writes (``work_dirs/<run>``)."""
    prog, args = dc.program(dc.split_env(cmd.words)[1])
    if '--work-dir' in args:
        return args[args.index('--work-dir') + 1].rstrip('/')
    if prog in ('tools/quickstart.sh', 'tools/quickstart.py'):
        return 'work_dirs/quickstart'
    if prog == 'tools/train.py':
        return f'work_dirs/{Path(args[0]).stem}'
    return None


#: scripts that start with tools/bootstrap.sh
BOOTSTRAPPING = ('tools/quickstart.sh', 'tools/run_tests.sh')


def _check_bootstrapped(ws: Path, env: dict[str, str], cmd: dc.DocCommand):
    """The bootstrap inside a workspace must have nothing to do: if it had, it would install
    the workspace (a temporary folder) into the environment in place of the checkout."""
    proc = subprocess.run(['bash', 'tools/bootstrap.sh', '--check'], cwd=ws, env=env,
                          capture_output=True, text=True)
    assert proc.returncode == 0, (
        f'{cmd.id} starts with the bootstrap, and {sys.prefix} is not current for this '
        f'checkout: run `bash tools/bootstrap.sh` (tools/run_tests.sh does) first.\n'
        f'{proc.stderr}')


@pytest.fixture(scope='session')
def doc_runs(tiny_nuscenes_root, tmp_path_factory):
    """Runs groups in workspaces; remembers the work dirs they wrote, so that a command that
    reads ``work_dirs/<run>/epoch_N.pth`` gets the one the documented command that writes it
    made (running that command first when no group has yet)."""
    base = tmp_path_factory.mktemp('docs')
    written: dict[str, Path] = {}

    def producer(run: str) -> dc.DocCommand:
        for c in FENCED:
            if kind(c) == 'run' and _work_dir_written(c) == run:
                return c
        raise AssertionError(f'no documented command writes {run}: the docs read a '
                             'checkpoint nobody can make')

    def run_group(group: list[dc.DocCommand]) -> Path:
        name = group[0].id.replace('/', '_').replace(':', '_')
        ws = _workspace(Path(tempfile.mkdtemp(prefix=f'{name}-', dir=base)) / 'ws',
                        tiny_nuscenes_root, group)
        for cmd in group:
            argv, env = _prepare(cmd, ws)
            if argv[:2] in (['bash', s] for s in BOOTSTRAPPING):
                _check_bootstrapped(ws, env, cmd)
            for run in dc.work_dirs_read(argv):
                if not (ws / run).exists():
                    if run not in written:
                        run_group([producer(run)])
                    (ws / run).symlink_to(written[run])
            proc = subprocess.run(argv, cwd=ws, env=env, capture_output=True, text=True,
                                  timeout=1200)
            out = (proc.stdout + proc.stderr)[-6000:]
            assert proc.returncode == 0, (
                f'{cmd.id}: `{cmd.text}`\nran as: {" ".join(argv)}\nin {ws}\n'
                f'exit {proc.returncode}:\n{out}')
            run = _work_dir_written(cmd)
            if run and (ws / run).is_dir():
                written.setdefault(run, ws / run)
        return ws

    return run_group


@pytest.mark.slow  # each group: seconds to ~2 min (trainings of one epoch on the tiny set)
@pytest.mark.parametrize('group', RUN_GROUPS, ids=[g[0].id for g in RUN_GROUPS])
def test_documented_commands_run_on_the_tiny_set(group, doc_runs):
    ws = doc_runs(group)
    for cmd in group:  # what a training or test command promises to leave behind
        run = _work_dir_written(cmd)
        if run:  # in the work dir, or in its runs' folders (detection_quickstart.py: one each)
            assert list((ws / run).rglob('epoch_*.pth')), f'{cmd.id}: no checkpoint in {run}'
