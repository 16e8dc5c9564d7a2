"""The shell commands of README.md and docs/*.md, and how the suite runs or checks each.

Where commands are:
- every line of a fenced ```` ```bash ```` block (backslash continuations joined, an indented
  line without one joined to the usage line above it, comments dropped), and
- inline code spans in prose that start like a command (``python``, ``bash``, ``pytest``,
  ``sudo``, ``git clone``, ``pip install``, ``.venv/bin/...``, ``NAME=value`` prefixes).
Other fences (``text``, ``python``, no language) hold no commands: a command-like line in
one of them is reported (:func:`commands_in_untagged_fences`), so a command cannot hide there.

What each kind gets (``tests/docs/test_documented_commands.py``):
- **marked** (``# needs: nuScenes, GPU`` on the command's line, or on a comment line of its
  own, which marks the commands below it up to the next comment or blank line): what the
  command needs is named from :data:`NEEDS`; the suite checks what it can without it: the
  script exists, the tool's argument parser accepts the arguments, the configs load with the
  ``--cfg-options`` applied.
- **usage lines** (upper-case placeholders such as ``CONFIG``, ``[...]`` optional parts): every
  ``--option`` they name exists in the tool's parser.
- **run**: everything else runs, in the order of its block, in a fresh workspace (the
  repository's entries linked into a temporary folder, with its own ``data/`` and
  ``work_dirs/``) on the tiny synthetic set, after the substitutions of
  :func:`substitute_lengths`: the tiny preset, one epoch per training, two benchmark
  iterations, ``epoch_N.pth`` read as ``epoch_1.pth``; ``pytest`` and ``tools/run_tests.sh``
  only collect (the tests they select are this suite's). A ``work_dirs/<run>`` the block reads
  but did not write comes from the documented command that writes it, run first.
- an inline command that is neither marked nor a usage line must be one of the fenced
  commands (which are run or checked there).
"""
from __future__ import annotations

import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOCS = ('README.md', *sorted(str(p.relative_to(REPO)) for p in (REPO / 'docs').glob('*.md')))

#: what a marked command may need (lower case; the doc writes them as it likes)
NEEDS = {
    'gpu': 'a CUDA GPU',
    'nuscenes': 'the real nuScenes dataset',
    'checkpoint': "a released checkpoint of the authors' (downloaded by the user)",
    'network': 'internet access',
    'root': 'root rights on the machine',
    'mmdetection3d': "a checkout of upstream mmdetection3d (projects/BEVFusion)",
    'tensorrt': 'TensorRT, installed from NVIDIA (its libraries; the headers are fetched)',
    'slurm': 'a Slurm cluster',
    'cpu-hours': 'hours of CPU time (a grid of full trainings; the same tool runs on a small '
                 'grid in the suite)',
}

#: upper-case words the docs' commands use as real values, not as placeholders
UPPER_CASE_VALUES = {'LSS'}

_FENCE = re.compile(r'^```(\S*)\s*$')
_ENV = re.compile(r'^[A-Z_][A-Z0-9_]*=')
_INLINE = re.compile(r'(?<!`)`([^`\n]+)`(?!`)')
_INLINE_START = re.compile(
    r'^(?:[A-Z_][A-Z0-9_]*=\S+\s+)*(?:python3?|bash|pytest|sudo|\.venv/bin/\S+)\s'
    r'|^(?:git clone|pip install)\s')
_PLACEHOLDER = re.compile(r'^[A-Z][A-Z0-9_]*\d*(?:\.[a-z]+)?$')
_NEEDS = re.compile(r'#\s*needs:\s*(.+)$', re.I)


@dataclass(frozen=True)
class DocCommand:
    doc: str                 # file relative to the repository, e.g. 'docs/tools.md'
    line: int                # 1-based line where the command starts
    text: str                # the command, continuations joined, comment dropped
    block: int               # index of its fenced block in the doc; -1 for inline code
    needs: tuple[str, ...] = field(default=())

    @property
    def id(self) -> str:
        return f'{self.doc}:{self.line}'

    @property
    def inline(self) -> bool:
        return self.block < 0

    @property
    def words(self) -> list[str]:
        return shlex.split(self.text)

    @property
    def is_usage(self) -> bool:
        """A usage line (synopsis): placeholders or optional ``[...]`` parts."""
        _, words = split_env(self.words)
        return any('[' in w or ']' in w or w == '...' or w == '|'
                   or (_PLACEHOLDER.match(w) and w not in UPPER_CASE_VALUES)
                   for w in words[1:])


def split_env(words: list[str]) -> tuple[dict[str, str], list[str]]:
    """``A=1 B=2 prog args`` -> ({'A': '1', 'B': '2'}, ['prog', 'args'])."""
    env = {}
    i = 0
    while i < len(words) and _ENV.match(words[i]):
        key, value = words[i].split('=', 1)
        env[key] = value
        i += 1
    return env, words[i:]


def _parse_needs(text: str) -> tuple[str, ...]:
    """``'nuScenes (v1.0-trainval), GPUs (2 x 4)'`` -> ``('nuscenes', 'gpus')``: the first
    word of each comma-separated item, lower case."""
    depth, items, item = 0, [], ''
    for ch in text:
        depth += (ch == '(') - (ch == ')')
        if depth == 0 and ch in ',;':
            items.append(item)
            item = ''
            if ch == ';':  # what follows a semicolon is prose
                break
        else:
            item += ch
    else:
        items.append(item)
    return tuple(re.split(r'[\s(]', w.strip(), maxsplit=1)[0].lower()
                 for w in items if w.strip())


def _strip_comment(line: str) -> tuple[str, str]:
    """(command part, comment part) of a shell line; '#' inside quotes is kept."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in '"\'':
            quote = ch
        elif ch == '#' and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip(), line[i:]
    return line.rstrip(), ''


def _fences(lines: list[str]):
    """(language, first content line index, content lines) of every fenced block."""
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if m:
            j = i + 1
            while j < len(lines) and not lines[j].startswith('```'):
                j += 1
            yield m.group(1), i + 1, lines[i + 1:j]
            i = j + 1
        else:
            i += 1


def fenced_commands(doc: str, text: str) -> list[DocCommand]:
    lines = text.splitlines()
    out = []
    for block, (lang, start, body) in enumerate(_fences(lines)):
        if lang not in ('bash', 'sh', 'shell'):
            continue
        group_needs: tuple[str, ...] = ()
        pending, pending_line = '', 0
        after_comment = False
        for k, raw in enumerate(body):
            code, comment = _strip_comment(raw)
            if not pending:
                if not code.strip():
                    # A comment paragraph (consecutive comment lines) with a `needs:` mark
                    # marks the commands below it; the next comment paragraph or a blank
                    # line ends the group.
                    m = _NEEDS.search(comment) if comment else None
                    if not after_comment:
                        group_needs = ()
                    if m:
                        group_needs += _parse_needs(m.group(1))
                    after_comment = bool(comment)
                    continue
                after_comment = False
                if raw[:1].isspace() and out and out[-1].block == block and body[k - 1].strip():
                    # an indented line without a backslash above it: a wrapped usage line
                    last = out.pop()
                    out.append(DocCommand(doc, last.line, f'{last.text} {code.strip()}', block,
                                          last.needs))
                    continue
                pending_line = start + k + 1
            cont = code.endswith('\\')
            pending += (code[:-1] if cont else code).strip() + ' '
            if cont:
                continue
            m = _NEEDS.search(comment)
            needs = _parse_needs(m.group(1)) if m else group_needs
            out.append(DocCommand(doc, pending_line, pending.strip(), block, needs))
            pending = ''
    return out


def inline_commands(doc: str, text: str) -> list[DocCommand]:
    """Command-like inline code spans outside fenced blocks."""
    lines = text.splitlines()
    in_fence = set()
    for _, start, body in _fences(lines):
        in_fence.update(range(start - 1, start + len(body) + 1))
    out = []
    for n, line in enumerate(lines):
        if n in in_fence:
            continue
        for m in _INLINE.finditer(line):
            span = m.group(1).strip()
            if _INLINE_START.match(span):
                # an inline mark: "(needs: root, network)" right after the span
                rest = line[m.end():] + ' ' + (lines[n + 1] if n + 1 < len(lines) else '')
                mark = re.match(r'\s*\(needs:\s*([^)]*)\)', rest)
                needs = _parse_needs(mark.group(1)) if mark else ()
                out.append(DocCommand(doc, n + 1, span, -1, needs))
    return out


def commands_in_untagged_fences(doc: str, text: str) -> list[str]:
    """Lines of non-shell fences that look like commands (they would escape the checks)."""
    found = []
    for lang, start, body in _fences(text.splitlines()):
        if lang in ('bash', 'sh', 'shell', 'python'):
            continue
        for k, raw in enumerate(body):
            if _INLINE_START.match(raw.strip()):
                found.append(f'{doc}:{start + k + 1}: {raw.strip()}')
    return found


def all_commands(repo: Path = REPO) -> list[DocCommand]:
    out = []
    for doc in DOCS:
        text = (repo / doc).read_text()
        out += fenced_commands(doc, text) + inline_commands(doc, text)
    return out


# --- running a command on the tiny set -----------------------------------------------------

#: the tool each launcher script hands its extra arguments to
LAUNCHED_TOOL = {
    'tools/dist_train.sh': 'tools/train.py', 'tools/dist_test.sh': 'tools/test.py',
    'tools/slurm_train.sh': 'tools/train.py', 'tools/slurm_test.sh': 'tools/test.py',
    'tools/quickstart.sh': 'tools/quickstart.py',
}

#: every training in the workspace runs one epoch over the tiny set
ONE_EPOCH = ['train_cfg.max_epochs=1', 'train_cfg.val_interval=1',
             'default_hooks.checkpoint.interval=1']

_EPOCH_CKPT = re.compile(r'epoch_\d+\.pth')


def program(words: list[str]) -> tuple[str, list[str]]:
    """('tools/x.py' or 'tools/x.sh' or '-m module' or the program, its arguments)."""
    if words and (words[0] in ('python', 'python3') or words[0].endswith('/bin/python')):
        if len(words) > 2 and words[1] == '-m':
            return f'-m {words[2]}', words[3:]
        return (words[1], words[2:]) if len(words) > 1 else (words[0], [])
    if words and words[0] == 'pytest':
        return '-m pytest', words[1:]
    if words and words[0] == 'bash' and len(words) > 1:
        return words[1], words[2:]
    return (words[0], words[1:]) if words else ('', [])


def _set_option(args: list[str], option: str, value: str) -> list[str]:
    """``--option value``: replace the value when present, else append."""
    if option in args:
        i = args.index(option)
        return args[:i + 1] + [value] + args[i + 2:]
    return args + [option, value]


def substitute_lengths(script: str, args: list[str]) -> list[str]:
    """The tiny-set sizes: the preset, epochs, iterations of the tools that have them."""
    args = [_EPOCH_CKPT.sub('epoch_1.pth', a) for a in args]
    if script in ('tools/quickstart.sh', 'tools/quickstart.py',
                  'tools/analysis_tools/quickstart_ablation.py'):
        args = _set_option(_set_option(args, '--preset', 'tiny'), '--epochs', '1')
    elif script == 'tools/dataset_converters/create_synthetic_nuscenes.py':
        args = _set_option(args, '--preset', 'tiny')
    elif script == 'tools/detection_quickstart.py':
        args = _set_option(args, '--epochs', '1')
    elif script in ('tools/train.py', 'tools/analysis_tools/k_sweep.py'):
        args = args + ['--cfg-options', *ONE_EPOCH]
    elif script == 'tools/analysis_tools/benchmark.py':
        args = _set_option(_set_option(args, '--iters', '2'), '--warmup', '1')
    elif script in ('-m pytest', 'tools/run_tests.sh'):
        # the tests they select are this suite's: here they only collect them
        args = args + ['--collect-only', '-q', '-p', 'no:cacheprovider']
    return args


#: options whose value a command writes (every other ``work_dirs/...`` argument it reads)
OUTPUT_OPTIONS = ('--work-dir', '--work-root', '--out-dir', '--out', '--out-json', '--out-md',
                  '--show-dir')


def work_dirs_read(args: list[str]) -> list[str]:
    """``work_dirs/<run>`` folders whose content a command reads (a checkpoint, a log)."""
    runs = []
    for i, a in enumerate(args):
        if a.startswith('work_dirs/') and not (i and args[i - 1] in OUTPUT_OPTIONS):
            parts = a.split('/')
            if len(parts) >= 2 and parts[1]:
                runs.append('/'.join(parts[:2]))
    return runs
