"""Stage 4: REINFORCE with the extrinsic and intrinsic rewards of RCM (lr 1e-5).

For the actions a_1..a_T of a sampled episode (a_T is STOP, or the last move when the step limit
ends it), with D the graph distance to the goal:
    r_t = D(s_t) - D(s_{t+1})  for every action,  plus [D(s_T) <= 3 m] on the final one
    R_extr(t) = sum_{t' >= t} gamma^(t'-t) r_t'           (gamma = 0.95)
    A_t = R_extr(t) + delta * R_intr                       (delta = 2; R_intr from the frozen critic)
    loss = -sum_t A_t log pi(a_t | s_t), averaged over episodes
Switches: `rl.extrinsic`, `rl.intrinsic` (the ablation rows), `rl.baseline` (subtract the batch mean
of A_t at each step, a variance-reduction baseline), `rl.value_baseline` (subtract instead a learned
V(h_t), the advantage actor-critic of R2R-EnvDrop: a small MLP on the navigator's detached h_t,
regressed on the same returns by its own Adam at `rl.value_lr`; a deviation), `rl.group_size` (sample
each instruction G times in the batch and subtract from A_t the mean A_t of its other samples still
walking at step t: a leave-one-out baseline, Kool et al. 2019; a deviation. It also cancels the part of
R_intr that depends on the instruction alone, which is the same for all G samples), `rl.normalize`
(divide A_t by its batch std), `rl.sl_weight` (add the supervised loss).
"""

from __future__ import annotations

import numpy as np
import torch
from rcm_core.critic import MatchingCritic
from rcm_core.dataset import Episode
from rcm_core.model import Navigator
from rcm_core.rollout import Rollout
from torch import nn

from .context import Context, FitResult, batches, fit, sync_gradients
from .critic_stage import critic_scores
from .supervised import selection_score, sl_loss


def extrinsic_rewards(ro: Rollout, success_distance: float) -> np.ndarray:
    """r_t [T, B]: progress towards the goal, plus the success indicator on each episode's last action."""
    active = np.stack(ro.active)  # [T, B]
    dist = np.stack(ro.distance + [ro.final_distance])  # [T + 1, B]
    r = (dist[:-1] - dist[1:]) * active
    last = active.shape[0] - 1 - np.argmax(active[::-1], axis=0)  # index of each episode's last action
    cols = np.arange(active.shape[1])
    r[last, cols] += (ro.final_distance <= success_distance).astype(float) * active[last, cols]
    return r


def discounted_returns(rewards: np.ndarray, active: np.ndarray, gamma: float) -> np.ndarray:
    """R(t) = r_t + gamma R(t+1) over each episode's own actions: [T, B]."""
    out = np.zeros_like(rewards, dtype=float)
    running = np.zeros(rewards.shape[1])
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = np.where(active[t], rewards[t] + gamma * running, 0.0)
        out[t] = running
    return out


def returns(ro: Rollout, r_intr: np.ndarray | None, cfg) -> np.ndarray:
    """A_t before any baseline: R_extr(t) + delta * R_intr on each episode's own actions, [T, B]."""
    active = np.stack(ro.active)
    a = np.zeros(active.shape)
    if cfg.extrinsic:
        a += discounted_returns(extrinsic_rewards(ro, cfg.success_distance), active, cfg.gamma)
    if cfg.intrinsic and r_intr is not None:
        a += cfg.delta * r_intr[None, :] * active
    return a


def group_baseline(a: np.ndarray, active: np.ndarray, group_size: int) -> np.ndarray:
    """Per step, the mean A_t of the other samples of the same instruction still walking (episodes
    i*G .. i*G+G-1 are one instruction's G samples), else the batch mean of the step: [T, B]."""
    steps, width = a.shape
    act = active.astype(float).reshape(steps, -1, group_size)
    own = a.reshape(steps, -1, group_size) * act
    others = act.sum(2, keepdims=True) - act
    loo = (own.sum(2, keepdims=True) - own) / np.maximum(others, 1)
    batch = own.sum((1, 2)) / np.maximum(act.sum((1, 2)), 1)
    return np.where(others > 0, loo, batch[:, None, None]).reshape(steps, width)


def advantages(ro: Rollout, r_intr: np.ndarray | None, cfg, values: np.ndarray | None = None) -> np.ndarray:
    """A_t less its baseline: the learned V(s_t) [T, B] when `values` is given, else with `rl.baseline`
    the leave-one-out mean of the instruction's samples (`rl.group_size` > 1) or the batch mean per
    step; divided by its std with `rl.normalize`."""
    active = np.stack(ro.active)
    a = returns(ro, r_intr, cfg)
    if values is not None:
        a = (a - values) * active
    elif cfg.baseline and cfg.group_size > 1:
        a = (a - group_baseline(a, active, cfg.group_size)) * active
    elif cfg.baseline:
        count = np.maximum(active.sum(1, keepdims=True), 1)
        a = (a - (a * active).sum(1, keepdims=True) / count) * active
    if cfg.normalize and active.any():
        a = a / (a[active].std() + 1e-8)  # rewards in metres: keep the step size independent of their scale
    return a


class ValueBaseline(nn.Module):
    """V(h_t): the expected return from the state behind decision t (EnvDrop's critic: MLP on h_t)."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.net(h).squeeze(-1)


def value_step(value: ValueBaseline, opt: torch.optim.Optimizer, ro: Rollout, target: np.ndarray,
               world_size: int = 1) -> tuple[np.ndarray, float]:
    """V(s_t) [T, B] of the rollout's states before this update (the baseline the policy gradient
    uses), and one Adam step on 0.5 (R_t - V(s_t))^2 over the active steps, averaged per episode
    (gradients averaged over ranks, as the navigator's)."""
    h = torch.stack(ro.states)  # [T, B, H], detached by the rollout
    mask = ro.active_mask().to(h.device)
    v = value(h)
    loss = 0.5 * (((torch.from_numpy(target).float().to(h.device) - v) ** 2) * mask).sum() / h.shape[1]
    opt.zero_grad()
    loss.backward()
    sync_gradients(value, world_size)
    opt.step()
    return (v.detach() * mask).cpu().numpy(), float(loss.detach())


def reinforce_loss(ro: Rollout, adv: np.ndarray, device: torch.device) -> torch.Tensor:
    logp = torch.stack(ro.log_prob)  # [T, B]
    mask = ro.active_mask().to(device)
    return -(torch.from_numpy(adv).float().to(device) * logp * mask).sum() / logp.shape[1]


def rl_loss(ctx: Context, agent, critic: MatchingCritic | None, batch: list[Episode], gen: torch.Generator,
            cfg, value: ValueBaseline | None = None,
            value_opt: torch.optim.Optimizer | None = None) -> tuple[torch.Tensor, dict]:
    """The loss of one RL step on `batch` (sampled walks, their rewards and every switch of `cfg`) and
    what the stage logs of it; with `value`, V takes its own Adam step first. The stage and the
    benchmarks (bench/bench_lanes.py, bench/bench_dropout.py) time the same step."""
    ro = agent.rollout(ctx.env, batch, "sample", generator=gen, record_critic=cfg.intrinsic,
                       record_states=value is not None)
    r_intr = critic_scores(ctx, critic, ro.critic_inputs(), [e.instruction for e in batch]).cpu().numpy() \
        if cfg.intrinsic else None
    info = {}
    values = None
    if value is not None:
        values, info["value_loss"] = value_step(value, value_opt, ro, returns(ro, r_intr, cfg), ctx.world_size)
    loss = reinforce_loss(ro, advantages(ro, r_intr, cfg, values), ctx.device)
    if cfg.sl_weight > 0:
        loss = loss + cfg.sl_weight * sl_loss(agent, ctx, batch)
    if cfg.entropy_weight > 0:
        loss = loss - cfg.entropy_weight * (torch.stack(ro.entropy) * ro.active_mask()).sum() / len(batch)
    info["train_success"] = float((ro.final_distance < cfg.success_distance).mean())
    if r_intr is not None:
        info["r_intr"] = float(r_intr.mean())
    return loss, info


def train_rl(ctx: Context, model: Navigator, critic: MatchingCritic | None, stage: str,
             extra: list[Episode] | None = None) -> FitResult:
    cfg = ctx.cfg.rl
    if cfg.intrinsic and critic is None:
        raise ValueError("rl.intrinsic needs a matching critic")
    group = cfg.group_size  # check_ranges made sure it divides the batch
    agent = ctx.agent(model)
    data = ctx.dataset.splits["train"] + list(extra or [])
    it = batches(data, ctx.cfg.common.batch_size // group, ctx.rng(stage))
    gen = torch.Generator().manual_seed(ctx.cfg.common.seed + 1000 * ctx.rank)
    value = value_opt = None
    if cfg.value_baseline:  # not saved with the stage's state: a resumed stage starts V afresh
        with torch.random.fork_rng(devices=[]):  # the same V on every rank; the stage's own draws untouched
            torch.manual_seed(ctx.cfg.common.seed + 7)
            value = ValueBaseline(model.cfg.trajectory_hidden).to(ctx.device)
        value_opt = torch.optim.Adam(value.parameters(), lr=cfg.value_lr)

    def step(_: int) -> tuple[torch.Tensor, dict]:
        batch = [e for e in next(it) for _ in range(group)]  # each instruction's samples side by side
        return rl_loss(ctx, agent, critic, batch, gen, cfg, value, value_opt)

    return fit(ctx, stage, model, cfg.lr, cfg.iterations, cfg.patience, step,
               lambda: selection_score(ctx, model), "spl", weight_decay=cfg.weight_decay,
               streams={"batches": it, "sampler": gen})
