"""Where in the episode does a navigator read its instruction? A per-step profile, teacher-forced.

The language-use check (`language_use`) says whether a navigator reads at all; this says when. Along
the reference path of each episode (teacher forcing, no dropout), at decision t:
- `p_own`: the mean probability of the teacher's action with the episode's own instruction;
- `p_other_path`: the same with another path's instruction of the house (`other_path_instructions`);
- `p_no_vision`: the same with every image feature zeroed;
- `p_straightest`: how often the teacher's action is the candidate nearest the agent's heading (STOP
  decisions left out), the share a walker that never turns would get right;
- `text_entropy` / `uniform_entropy`: the entropy of the textual attention over the words against a
  uniform one's (log of the words): near the uniform value the attention reads nothing in particular;
- `text_centre`: where the textual attention's mass lies, as a fraction of the instruction;
- `by_kind`: `p_own` and `p_other_path` over the decisions of one kind, at the first decision and
  after it: STOP, a move to the straightest candidate, or a turn (any other move);
- `open_decisions`: `p_own`, `p_other_path` and `p_names_swapped` (every room and object name swapped,
  `swapped_names`) over the decisions that the turn words leave open (`turn_choices`: another path of
  the split's shape from the same start, with the same turn words, parts from the reference there)
  and over the others (`settled`). A navigator that reads the names has `p_own` above
  `p_names_swapped` at the open ones;
- `names_listener`: over the episodes whose instruction names something, r, the reference walk's
  log-likelihood ratio with its own names against the names swapped (what `supervised.names_contrast`
  trains), its mean and the share of episodes with r > 0, with vision and with every image feature
  zeroed. A navigator that checks the names against what it sees has r > 0 with vision and about 0
  without; one whose r stays without vision tells swapped instructions from real ones by their words.
A navigator that follows its instruction has `p_own` well above `p_other_path` at every step, not
only the first.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from rcm_core.conventions import STOP
from rcm_core.dataset import Episode, R2RDataset
from rcm_core.env import PanoramicEnv
from rcm_core.geometry import wrap_angle
from rcm_core.model import Navigator
from rcm_core.rollout import NavigatorAgent
from rcm_core.vocabulary import Vocabulary

from .language_use import other_path_instructions, swapped_names, without_vision
from .turn_choices import OpenDecisions


def _teacher_pass(agent: NavigatorAgent, dataset: R2RDataset, episodes: list[Episode], max_steps: int):
    """(p of the teacher action [T, B], active [T, B], textual attention [B, T, L] or None, word mask [B, L])."""
    seen: list[torch.Tensor] = []
    mask_box: list[torch.Tensor] = []

    def hook(_module, inputs, output) -> None:
        seen.append(output[1].detach())
        if len(inputs) > 2 and inputs[2] is not None:
            mask_box[:] = [inputs[2]]

    handle = agent.policy.text_attention.register_forward_hook(hook)
    try:
        with torch.no_grad():
            ro = agent.rollout(PanoramicEnv(dataset, max_steps), episodes, "teacher")
    finally:
        handle.remove()
    p = torch.exp(-torch.stack(ro.target_nll)).float().numpy()
    active = np.stack(ro.active)
    if not seen:
        return p, active, None, None
    att = seen[0] if seen[0].dim() == 3 else torch.stack(seen, 1)  # per-step calls (text feedback)
    return p, active, att.float().numpy(), mask_box[0].numpy() if mask_box else None


INACTIVE, STOPS, STRAIGHT, TURN = -1, 0, 1, 2
KINDS = {"stop": STOPS, "straight": STRAIGHT, "turn": TURN}


def decision_kinds(dataset: R2RDataset, episodes: list[Episode], max_steps: int) -> np.ndarray:
    """[T, B] the kind of each teacher decision along the reference path: STOPS, STRAIGHT (to the
    candidate nearest the agent's heading), TURN (any other candidate), INACTIVE after the end."""
    env = PanoramicEnv(dataset, max_steps)
    obs = env.reset(episodes)
    rows = []
    while not env.all_done:
        kind = np.full(len(episodes), INACTIVE)
        for i, st in enumerate(env.states):
            if st.done:
                continue
            if obs.teacher[i] == STOP:
                kind[i] = STOPS
                continue
            c = env.candidates(st.episode.scan, st.node)
            nearest = int(np.argmin(np.abs(wrap_angle(c.heading - st.heading)))) + 1
            kind[i] = STRAIGHT if nearest == obs.teacher[i] else TURN
        rows.append(kind)
        obs = env.step(np.where(obs.done, 0, np.maximum(obs.teacher, 0)))
    return np.stack(rows)


def reading_profile(model: Navigator, vocab: Vocabulary, dataset: R2RDataset, episodes: list[Episode],
                    max_steps: int, steps: int = 6, seed: int = 0, precision: str = "fp32") -> dict:
    """The figures of the module docstring for decisions 0 .. steps-1 (lists, one value per step)."""
    was_training = model.training
    model.eval()
    agent = NavigatorAgent(model, vocab, next(model.parameters()).device, precision)
    try:
        p_own, active, att, word_mask = _teacher_pass(agent, dataset, episodes, max_steps)
        p_other, active_other, _, _ = _teacher_pass(
            agent, dataset, other_path_instructions(episodes, np.random.default_rng(seed)), max_steps)
        blind_data = without_vision(dataset)  # built once for both blind passes
        p_blind, _, _, _ = _teacher_pass(agent, blind_data, episodes, max_steps)
        swapped = swapped_names(episodes, np.random.default_rng(seed))
        p_names, _, _, _ = _teacher_pass(agent, dataset, swapped, max_steps)
        p_names_blind, _, _, _ = _teacher_pass(agent, blind_data, swapped, max_steps)
    finally:
        model.train(was_training)
    steps = min(steps, len(active))
    out: dict[str, Any] = {"p_own": [], "p_other_path": [], "p_no_vision": [], "text_entropy": [],
                                   "uniform_entropy": [], "text_centre": [], "decisions": []}
    words = word_mask.sum(1) if word_mask is not None else None
    for t in range(steps):
        on = active[t]
        out["decisions"].append(int(on.sum()))
        out["p_own"].append(float(p_own[t][on].mean()))
        out["p_other_path"].append(float(p_other[t][active_other[t]].mean()))  # the same path, so the same steps
        out["p_no_vision"].append(float(p_blind[t][on].mean()))
        if att is not None and words is not None:
            w = att[on, t]
            ent = -(w * np.log(np.clip(w, 1e-12, None))).sum(1)
            pos = np.arange(w.shape[1])[None, :] / np.maximum(words[on, None] - 1, 1)
            out["text_entropy"].append(float(ent.mean()))
            out["uniform_entropy"].append(float(np.log(words[on]).mean()))
            out["text_centre"].append(float((w * pos).sum(1).mean()))
    kinds = decision_kinds(dataset, episodes, max_steps)
    moves = [(kinds[t] == STRAIGHT)[kinds[t] >= STRAIGHT] for t in range(min(steps, len(kinds)))]
    out["p_straightest"] = [float(m.mean()) if m.size else float("nan") for m in moves]
    is_open = OpenDecisions(dataset).mask(episodes, len(active))
    open_decisions = {}
    for name, sel in (("open", active & is_open), ("settled", active & ~is_open)):
        if sel.any():
            open_decisions[name] = {"decisions": int(sel.sum()), "p_own": float(p_own[sel].mean()),
                                    "p_other_path": float(p_other[sel].mean()),
                                    "p_names_swapped": float(p_names[sel].mean())}
    named = np.array([x.instruction != e.instruction for x, e in zip(swapped, episodes)])
    if named.any():
        def ratios(own: np.ndarray, other: np.ndarray) -> np.ndarray:
            logs = np.log(np.clip(own, 1e-30, None)) - np.log(np.clip(other, 1e-30, None))
            return (logs * active).sum(0)[named]  # [episodes with a name]

        seen, blind = ratios(p_own, p_names), ratios(p_blind, p_names_blind)
        out["names_listener"] = {"episodes": int(named.sum()), "mean_r": float(seen.mean()),
                                 "right": float((seen > 0).mean()), "mean_r_no_vision": float(blind.mean()),
                                 "right_no_vision": float((blind > 0).mean())}
    n = min(len(kinds), len(p_own))
    kinds, p_own, p_other = kinds[:n], p_own[:n], p_other[:n]
    by_kind = {}
    for name, k in KINDS.items():
        for when, rows in (("first", slice(0, 1)), ("later", slice(1, n))):
            sel = kinds[rows] == k
            if sel.any():
                by_kind[f"{name}_{when}"] = {"decisions": int(sel.sum()), "p_own": float(p_own[rows][sel].mean()),
                                             "p_other_path": float(p_other[rows][sel].mean())}
    out["by_kind"] = by_kind
    out["open_decisions"] = open_decisions
    return out


def format_profile(profile: dict) -> str:
    """A small table, one column per decision."""
    rows = [("decision t", [str(t) for t in range(len(profile["p_own"]))])]
    labels = (("p(a*) own instruction", "p_own"), ("p(a*) another path's", "p_other_path"),
              ("p(a*) no vision", "p_no_vision"), ("a* = straightest", "p_straightest"),
              ("text attention entropy", "text_entropy"), ("  uniform entropy", "uniform_entropy"),
              ("text attention centre", "text_centre"))
    for label, key in labels:
        if profile.get(key):
            rows.append((label, [f"{v:.2f}" for v in profile[key]]))
    width = max(len(label) for label, _ in rows)
    lines = [f"{label:<{width}}  " + " ".join(f"{v:>5}" for v in values) for label, values in rows]
    lines.append("p(a*) by decision kind: own / another path's instruction (decisions)")
    for name, f in profile.get("by_kind", {}).items():
        lines.append(f"  {name:<15} {f['p_own']:.2f} / {f['p_other_path']:.2f}  ({f['decisions']})")
    if profile.get("open_decisions"):
        lines.append("p(a*) where the turn words leave the way open, and elsewhere: own / another path's / names "
                     "swapped (decisions)")
        for name, f in profile["open_decisions"].items():
            lines.append(f"  {name:<15} {f['p_own']:.2f} / {f['p_other_path']:.2f} / {f['p_names_swapped']:.2f}"
                         f"  ({f['decisions']})")
    if profile.get("names_listener"):
        f = profile["names_listener"]
        lines.append(f"own names against swapped ones, the walk's log-likelihood ratio r over {f['episodes']} "
                     f"episodes: mean {f['mean_r']:.2f}, r > 0 in {100 * f['right']:.0f} %; without vision "
                     f"{f['mean_r_no_vision']:.2f}, {100 * f['right_no_vision']:.0f} %")
    return "\n".join(lines)
