"""The critic node's ROS-free core: a loaded matching critic that scores (trajectory, instruction)
pairs with R_intr = p(X | tau) ** (1 / |X|), one at a time or batched (docs/models.md)."""

from __future__ import annotations

from pathlib import Path

import torch
from rcm_core.checkpoint import load_model
from rcm_core.critic import CriticConfig, MatchingCritic, length_normalised, require_kind
from rcm_core.model import resolve_device

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "assets" / "critic_default.pt"


class TrajectoryScorer:
    """The matching critic of a checkpoint (the shipped default when none is given)."""

    def __init__(self, checkpoint: Path | None = None, device: str = "cpu") -> None:
        self.path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        model, self.vocab, blob = load_model(self.path, "critic", MatchingCritic, CriticConfig)
        require_kind(model, False, self.path)
        self.device = resolve_device(device)
        self.model = model.to(self.device).float().eval()
        self.feature_dim = int(blob["feature_dim"])

    def score(self, panoramas, actions, instruction: str) -> float:
        return self.score_batch([(panoramas, actions, instruction)])[0][0]

    @torch.no_grad()
    def score_batch(self, items: list[tuple]) -> tuple[list[float], list[float], list[int]]:
        """(panoramas [T, 36, F], actions [T, F], instruction) each -> (R_intr, log p(X | tau), |X|) lists."""
        tokens, lengths = self.vocab.batch([text for _, _, text in items])
        steps = torch.tensor([len(a) for _, a, _ in items])
        t_max, f = int(steps.max()), items[0][1].shape[1]
        panos = torch.zeros(len(items), t_max, items[0][0].shape[1], f)
        acts = torch.zeros(len(items), t_max, f)
        for i, (p, a, _) in enumerate(items):
            panos[i, : len(a)], acts[i, : len(a)] = torch.from_numpy(p), torch.from_numpy(a)
        lengths_t = torch.from_numpy(lengths)
        log_probs = self.model.instruction_log_prob(panos.to(self.device), acts.to(self.device), steps,
                                                    torch.from_numpy(tokens).to(self.device), lengths_t).cpu()
        # R_intr as MatchingCritic.intrinsic_reward computes it, from the same decoder pass
        scores = length_normalised(log_probs, lengths_t)
        return scores.tolist(), log_probs.tolist(), [int(n) for n in lengths]
