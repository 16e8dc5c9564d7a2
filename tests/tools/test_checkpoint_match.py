"""tools/test.py refuses a checkpoint that does not fit the config's model
(GaussianLSSCheckpointMatchHook), naming the keys; a fitting one evaluates."""
from __future__ import annotations

import re

import pytest
import torch


def test_mismatch_lists_missing_unexpected_and_shapes():
    from projects.GaussianLSS.gaussianlss.engine.checkpoint_match_hook import \
        checkpoint_mismatch

    model = {'a.weight': torch.zeros(2, 3), 'b.bias': torch.zeros(4), 'c': torch.zeros(1)}
    ckpt = {'module.a.weight': torch.zeros(2, 3), 'b.bias': torch.zeros(5),
            'd.weight': torch.zeros(1)}
    assert checkpoint_mismatch(ckpt, model) == dict(
        missing=['c'], unexpected=['d.weight'], shapes=[('b.bias', (5, ), (4, ))])
    assert checkpoint_mismatch(model, model) == dict(missing=[], unexpected=[], shapes=[])


def test_test_tool_stops_on_a_checkpoint_of_another_config(tiny_cfg, tiny_lss_cfg,
                                                          random_checkpoint, tmp_path):
    """The GaussianLSS tiny model's checkpoint given to the LSS config: mmengine alone would
    load what fits and evaluate a partly random model."""
    from tools import test as test_tool

    with pytest.raises(ValueError, match=re.escape('does not fit the model of this config')) \
            as err:
        test_tool.main([str(tiny_lss_cfg), str(random_checkpoint), '--work-dir',
                        str(tmp_path / 'lss')])
    message = str(err.value)
    assert str(random_checkpoint) in message
    assert 'checkpoint tensors have no place in the model' in message
    assert 'view_transform.' in message  # the transform's layers differ, and are named

    # the same checkpoint with one tensor removed, on its own config
    state = torch.load(random_checkpoint, map_location='cpu')
    dropped = sorted(state['state_dict'])[0]
    del state['state_dict'][dropped]
    partial = tmp_path / 'partial.pth'
    torch.save(state, partial)
    with pytest.raises(ValueError, match=re.escape(f"1 model tensors are not in the checkpoint "
                                                   f"(e.g. ['{dropped}'])")):
        test_tool.main([str(tiny_cfg), str(partial), '--work-dir', str(tmp_path / 'partial')])

    metrics = test_tool.main([str(tiny_cfg), str(random_checkpoint), '--work-dir',
                              str(tmp_path / 'glss')])
    assert metrics  # the fitting checkpoint evaluates
