"""The optimiser and learning-rate schedule of the training stages."""

from __future__ import annotations

import pytest
import torch

from shapepose.train.schedule import END_DIV, START_DIV, WARMUP, learning_rate, make_optimizer


def test_onecycle_warms_up_peaks_and_decays() -> None:
    total, peak = 1000, 2e-3
    lrs = [learning_rate("onecycle", s, total, peak) for s in range(total)]
    warm = int(round(WARMUP * total))
    assert lrs[0] == pytest.approx(peak / START_DIV)
    assert max(lrs) == pytest.approx(peak) and lrs.index(max(lrs)) == warm
    assert all(a <= b for a, b in zip(lrs[:warm], lrs[1:warm + 1]))          # rising
    assert all(a >= b for a, b in zip(lrs[warm:], lrs[warm + 1:]))           # then falling
    assert lrs[-1] < peak / 100 and learning_rate("onecycle", total, total, peak) == pytest.approx(peak / END_DIV)
    assert all(learning_rate("constant", s, total, peak) == peak for s in (0, 500, 999))
    with pytest.raises(ValueError, match="schedule"):
        learning_rate("step", 0, total, peak)


def test_weight_decay_skips_biases_and_norms() -> None:
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4), torch.nn.Flatten(),
                              torch.nn.Linear(4, 2))
    opt = make_optimizer(net, 1e-3, 0.05)
    decayed = {id(p) for p in opt.param_groups[0]["params"]}
    assert opt.param_groups[0]["weight_decay"] == 0.05 and opt.param_groups[1]["weight_decay"] == 0.0
    assert decayed == {id(net[0].weight), id(net[3].weight)}
    assert len(opt.param_groups[1]["params"]) == 4   # conv bias, BN weight and bias, linear bias
