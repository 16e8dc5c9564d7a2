"""configs/metafile.yml (mmdet3d's metafile format) and the README's model zoo table agree with
the configs: every path exists, every number is cited where it comes from, every released
checkpoint is in both."""
from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
META = REPO / 'configs' / 'metafile.yml'


@pytest.fixture(scope='module')
def meta() -> dict:
    return yaml.safe_load(META.read_text())


def _zoo_rows() -> list[str]:
    text = (REPO / 'README.md').read_text()
    assert '\n## Model zoo\n' in text, 'README.md has no "## Model zoo" section'
    section = text.split('\n## Model zoo\n', 1)[1].split('\n## ', 1)[0]
    rows = [line for line in section.splitlines() if line.startswith('| ')]
    assert len(rows) >= 3, 'the model zoo table has no rows'
    return rows[1:]  # the header row; the |---| line does not start with '| '


def _header(path: Path) -> str:
    lines = []
    for line in path.read_text().splitlines():
        if not line.startswith('#'):
            break
        lines.append(line[1:].strip())
    return ' '.join(lines)


def test_metafile_structure_and_paths(meta):
    collections = {c['Name'] for c in meta['Collections']}
    names = [m['Name'] for m in meta['Models']]
    assert len(names) == len(set(names)), 'model names must be unique'
    for m in meta['Models']:
        assert m['In Collection'] in collections, m['Name']
        cfg = REPO / m['Config']
        assert cfg.is_file(), f"{m['Name']}: {m['Config']} does not exist"
        assert cfg.stem == m['Name'], 'the name is the config file name, as mmdet3d does'
        if 'Results' in m:
            assert 'not measured here' in m['Metadata']['Results Source'], m['Name']
            for result in m['Results']:
                assert result['Dataset'] == 'nuScenes'
                for key in result['Metrics']:  # labelled as the paper's or the authors'
                    assert key.endswith(('(paper)', '(authors)')), (m['Name'], key)
        if 'Weights' in m:
            conv = m['Metadata']['Weights Conversion']
            assert conv.startswith(
                'python tools/model_converters/convert_official_checkpoint.py '), m['Name']
            given = re.search(r'--config (\S+)', conv)
            if given:
                assert given.group(1) == m['Config'], m['Name']
    for c in meta['Collections']:
        assert (REPO / c['README']).is_file(), c['README']


def test_metafile_lists_every_full_size_config(meta):
    listed = {m['Config'] for m in meta['Models']}
    for path in sorted((REPO / 'configs').rglob('*.py')):
        rel = str(path.relative_to(REPO))
        if '_base_' in path.parts or 'quickstart' in path.parts or \
                path.stem.endswith(('-mini', '_cpu')):
            continue
        assert rel in listed, f'{rel} is missing from configs/metafile.yml'


def test_metafile_numbers_are_the_ones_the_configs_cite(meta):
    """Every segmentation number appears in its config's header (which names the paper cell);
    the detection numbers are the authors' config header's."""
    for m in meta['Models']:
        header = _header(REPO / m['Config'])
        for result in m.get('Results', []):
            for key, value in result['Metrics'].items():
                assert f'{value:.1f}' in header, (m['Name'], key, value)


def test_readme_zoo_rows_point_at_existing_configs_and_the_metafile_weights(meta):
    weights = {m['Weights']: m for m in meta['Models'] if 'Weights' in m}
    seen = set()
    for row in _zoo_rows():
        paths = re.findall(r'`(?:[^`]* )?(configs/[^` ]+\.py)`', row)
        assert paths, f'zoo row without a config: {row[:80]}'
        for p in paths:
            assert (REPO / p).is_file(), f'{p} (README model zoo) does not exist'
        assert 'python tools/model_converters/convert_official_checkpoint.py ' in row, row[:80]
        links = re.findall(r'\]\((https?://[^)]+)\)', row)
        assert len(links) == 1, row[:80]
        assert links[0] in weights, f'{links[0]} is not a Weights of configs/metafile.yml'
        # the config that evaluates it here is the metafile's entry for the same weights
        assert paths[-1] == weights[links[0]]['Config'], row[:80]
        seen.add(links[0])
    assert seen == set(weights), 'every released checkpoint of the metafile has a zoo row'
