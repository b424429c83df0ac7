"""The reading profile: per-step teacher-action probabilities and what the textual attention does.

Checked on the tiny world against facts that hold by construction: probabilities are probabilities,
the attention's entropy never exceeds the uniform one's and equals it when the textual keys carry
nothing, and a navigator whose action scores ignore the words gives the same p(a*) with any
instruction."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import small_config


@pytest.fixture(scope="module")
def trained(tiny_world: Path, tiny_models: dict, tmp_path_factory: pytest.TempPathFactory):
    from rcm_trainer.context import Context

    ctx = Context.create(small_config(tiny_world, tmp_path_factory.mktemp("reading"), "common.precision=fp32"))
    return ctx, ctx.load_navigator(tiny_models["navigator"])


def _profile(ctx, model):
    from rcm_trainer.reading import reading_profile

    return reading_profile(model, ctx.vocab, ctx.dataset, ctx.dataset.splits["train"], ctx.cfg.common.max_steps, 4)


def test_profile_of_a_trained_navigator_is_well_formed(trained) -> None:
    ctx, model = trained
    model.train()
    prof = _profile(ctx, model)
    assert model.training  # the profile runs without dropout and hands the model back as it was
    assert prof["decisions"][0] == len(ctx.dataset.splits["train"])
    assert all(a >= b for a, b in zip(prof["decisions"], prof["decisions"][1:]))
    for key in ("p_own", "p_other_path", "p_no_vision", "p_straightest", "text_centre"):
        assert all(0.0 <= v <= 1.0 for v in prof[key] if not np.isnan(v)), key
    assert all(e <= u + 1e-5 for e, u in zip(prof["text_entropy"], prof["uniform_entropy"]))
    # p_own at step 0 is the mean p of the teacher's first action under the navigator's own forward pass
    from rcm_core.rollout import NavigatorAgent
    with torch.no_grad():
        ro = NavigatorAgent(model.eval(), ctx.vocab).rollout(ctx.env, ctx.dataset.splits["train"], "teacher")
    assert prof["p_own"][0] == pytest.approx(float(torch.exp(-ro.target_nll[0]).mean()), abs=1e-5)
    split = prof["open_decisions"]
    assert sum(f["decisions"] for f in split.values()) == sum(f["decisions"] for f in prof["by_kind"].values())
    assert split["open"]["decisions"] > 0  # the tiny world's paths leave some decisions to the names
    assert all(0.0 <= f[k] <= 1.0 for f in split.values() for k in ("p_own", "p_other_path", "p_names_swapped"))
    # the names listener: r summed over each episode's decisions, from the same passes
    listener = prof["names_listener"]
    assert listener["episodes"] == len(ctx.dataset.splits["train"])  # every tiny instruction names something
    from rcm_trainer.language_use import swapped_names
    with torch.no_grad():
        swapped = NavigatorAgent(model, ctx.vocab).rollout(
            ctx.env, swapped_names(ctx.dataset.splits["train"], np.random.default_rng(0)), "teacher")
    r = ((torch.stack(swapped.target_nll) - torch.stack(ro.target_nll)) * ro.active_mask()).sum(0)
    assert listener["mean_r"] == pytest.approx(float(r.mean()), abs=1e-3)
    assert listener["right"] == pytest.approx(float((r > 0).float().mean()), abs=1e-6)
    assert 0.0 <= listener["right_no_vision"] <= 1.0


def test_attention_without_textual_keys_is_uniform_and_blind_scoring_ignores_the_words(trained) -> None:
    ctx, model = trained
    import copy

    blank = copy.deepcopy(model)
    with torch.no_grad():
        blank.text_attention.w_x.weight.zero_()  # every word gets the same score
    prof = _profile(ctx, blank)
    assert prof["text_entropy"] == pytest.approx(prof["uniform_entropy"], abs=1e-4)
    assert prof["text_centre"] == pytest.approx([0.5] * len(prof["text_centre"]), abs=1e-4)
    with torch.no_grad():  # and the action scores no longer see c_text (nor c_vis, which c_text steers)
        h = blank.cfg.trajectory_hidden
        blank.w_c.weight[:, h:].zero_()
    prof = _profile(ctx, blank)
    assert prof["p_other_path"] == pytest.approx(prof["p_own"], abs=1e-5)
    for f in prof["by_kind"].values():
        assert f["p_other_path"] == pytest.approx(f["p_own"], abs=1e-5)
    for f in prof["open_decisions"].values():
        assert f["p_names_swapped"] == pytest.approx(f["p_own"], abs=1e-5)
    assert prof["names_listener"]["mean_r"] == pytest.approx(0.0, abs=1e-4)  # blind to the words: r = 0
    assert prof["names_listener"]["mean_r_no_vision"] == pytest.approx(0.0, abs=1e-4)


def test_decision_kinds_cover_every_teacher_decision_once(trained) -> None:
    from rcm_trainer.reading import INACTIVE, STOPS, TURN, decision_kinds

    ctx, model = trained
    eps = ctx.dataset.splits["train"]
    kinds = decision_kinds(ctx.dataset, eps, ctx.cfg.common.max_steps)
    assert (kinds[0] != STOPS).all()  # reference paths have at least one edge
    for b, e in enumerate(eps):  # one decision per edge and a STOP, then nothing
        col = kinds[:, b]
        assert list(col[:len(e.path)]).count(STOPS) == 1 and col[len(e.path) - 1] == STOPS
        assert (col[len(e.path):] == INACTIVE).all()
    assert (kinds == TURN).any()
    prof = _profile(ctx, model)
    assert sum(f["decisions"] for f in prof["by_kind"].values()) == int((kinds >= 0).sum())


def test_cli_reading_prints_the_profile_and_rejects_an_unknown_split(tiny_world: Path, tiny_models: dict,
                                                                      tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture) -> None:
    from rcm_trainer.cli import main

    base = ["reading", "--checkpoint", str(tiny_models["navigator"]), "--data", str(tiny_world), "--out", str(tmp_path),
            "--set", "common.progress=false", "--steps", "3"]
    assert main(base) == 0
    out = capsys.readouterr().out
    assert "p(a*) another path's" in out and "turn words leave the way open" in out
    assert len(json.loads(out.strip().splitlines()[-1])["p_own"]) == 3
    assert main(base + ["--split", "nope"]) == 1
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "nope" in err
