"""The decisions a path's turn words leave open (rcm_trainer.turn_choices), and the supervised loss that
weighs them (`supervised.open_step_weight`). ROS-free."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import small_config
from rcm_core.graph import NavGraph


def corridor() -> NavGraph:
    """A corridor 0-1-2-3-4-5 north (+y) in 2 m steps, a branch 2-6-7-8 bearing 19 degrees east of
    north from node 2 (still "straight"), and a side room 9 off node 3, 3 m to the west ("left")."""
    pos = [(0.0, 2.0 * i, 1.5) for i in range(6)]
    step = np.array([math.sin(math.radians(19)), math.cos(math.radians(19)), 0.0]) * 2.1
    pos += [tuple(np.array(pos[2]) + k * step) for k in (1, 2, 3)]
    pos.append((-3.0, 6.0, 1.5))
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (2, 6), (6, 7), (7, 8), (3, 9)]
    nb: list[list[int]] = [[] for _ in pos]
    for a, b in edges:
        nb[a].append(b)
        nb[b].append(a)
    return NavGraph("corridor", [f"v{i}" for i in range(len(pos))], np.array(pos), [sorted(n) for n in nb])


def test_turn_words_read_the_geometry_like_an_annotator() -> None:
    from rcm_trainer.turn_choices import turn_words

    g = corridor()
    assert turn_words(g, [0, 1, 2, 3, 4, 5], heading=0.0) == ("straight",)
    assert turn_words(g, [0, 1, 2, 6, 7], heading=0.0) == ("straight",)  # 19 degrees is no turn
    assert turn_words(g, [0, 1, 2, 3, 9], heading=0.0) == ("straight", "left")
    assert turn_words(g, [0, 1, 2, 3, 4, 5], heading=math.pi) == ("around",)  # starting south
    assert turn_words(g, [0, 1, 2, 3, 4, 5], heading=math.pi / 2) == ("left",)  # starting east
    g.positions[5, 2] = 4.5  # the last step climbs a floor
    assert turn_words(g, [0, 1, 2, 3, 4, 5], heading=0.0) == ("straight", "up")


def test_open_decisions_are_where_a_path_with_the_same_turns_parts() -> None:
    from rcm_trainer.turn_choices import open_decisions

    g = corridor()
    # 0..5 (5 edges, 10 m) and 0,1,2,6,7 / 0,1,2,6,7,8 ("straight" too) part at node 2 (decision 2);
    # 0..4 (4 edges, 8 m) stops where 0..5 goes on (decision 4); 0,1,2,3,9 says "left" and parts nowhere
    assert open_decisions(g, [0, 1, 2, 3, 4, 5], 0.0) == {2, 4}
    assert open_decisions(g, [0, 1, 2, 3, 9], 0.0) == frozenset()  # the only path that turns left
    assert 4 in open_decisions(g, [0, 1, 2, 6, 7], 0.0)  # 0,1,2,6,7,8 goes on where it stops


def test_open_step_weight_weighs_the_open_decisions_of_the_teacher_forced_loss(tiny_world: Path,
                                                                               tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import sl_loss, train_supervised
    from rcm_trainer.turn_choices import OpenDecisions

    from rcm_trainer.config import load_config

    ctx = Context.create(small_config(tiny_world, tmp_path, "supervised.iterations=2",
                                      "supervised.open_step_weight=3"))
    model = ctx.new_navigator().eval()  # no dropout: the same rollout each call
    agent = ctx.agent(model)
    batch = ctx.dataset.splits["train"][:12]
    opened = OpenDecisions(ctx.dataset)
    assert any(opened(e) for e in batch), "the tiny world's paths leave some decisions open"
    ro = agent.rollout(ctx.env, batch, "teacher")
    nll = torch.stack(ro.target_nll).detach()  # [T, B]
    active = ro.active_mask()
    weight = torch.ones_like(active)
    for b, e in enumerate(batch):
        for t in opened(e):
            weight[t, b] = 4.0
    expected = (nll * active * weight).sum() / (active * weight).sum()
    with torch.no_grad():
        plain = sl_loss(agent, ctx, batch)
        weighted = sl_loss(agent, ctx, batch, open_steps=opened, open_step_weight=3.0)
    assert torch.allclose(plain, (nll * active).sum() / active.sum(), atol=1e-5)
    assert torch.allclose(weighted, expected, atol=1e-5)
    assert not torch.allclose(weighted, plain, atol=1e-4)
    train_supervised(ctx, ctx.new_navigator(), "sl")  # the stage runs with it
    with pytest.raises(ValueError, match="supervised.open_step_weight"):
        load_config(sets=["supervised.open_step_weight=-1"])
