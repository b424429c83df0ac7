"""The navigator node's ROS-free core: turns observations into moves with a loaded navigator.

Owns per-episode state (encoded instruction, trajectory LSTM state, previous action) and the match
between an observation and its instruction (observations name their instruction by key; one that
arrives before its instruction waits for it). A new instruction drops any episode in progress, so it
starts over cleanly. Greedy by default; sampling as an option; or critic-reranked beam search over a
pre-explored map (`BeamPlanner`): at the first observation of an episode the decider searches and
waits for the critic's scores of the finished hypotheses (`pending`, `complete_plan`), then walks the
chosen path, falling back to greedy decisions if the world does not match the map.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from rcm_interfaces_py.messages import MoveCommand, Observation, instruction_key, normalize_instruction
from rcm_sim_node.dataset import Episode, R2RDataset
from rcm_sim_node.env import PanoramicEnv
from rcm_sim_node.geometry import view_orientation

from .beam import BeamConfig, BeamSearchResult, beam_search, rerank
from .checkpoint import load_model
from .language import UNK
from .model import Navigator, NavigatorConfig

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "assets" / "navigator_default.pt"


@dataclass
class _Episode:
    serial: int
    step: int
    state: tuple[torch.Tensor, torch.Tensor]
    prev: torch.Tensor
    last_move: MoveCommand | None = None
    plan: list[str] | None = None  # beam mode: the chosen path's viewpoints, from the start


class BeamPlanner:
    """The map beam search runs on: the R2R files of `data_dir` (graphs and features of `split`)."""

    def __init__(self, data_dir: Path, split: str, feature_file: Path | None = None,
                 cfg: BeamConfig | None = None) -> None:
        self.cfg = cfg or BeamConfig()
        if self.cfg.beam_size < 1 or not 0.0 <= self.cfg.speaker_weight <= 1.0:
            raise ValueError(f"beam_size {self.cfg.beam_size} must be >= 1 and speaker_weight "
                             f"{self.cfg.speaker_weight} in [0, 1]")
        self.dataset = R2RDataset(Path(data_dir), (split,), feature_file=feature_file)
        self.env = PanoramicEnv(self.dataset)

    def search(self, model: Navigator, obs: Observation, instruction: str, words, device) -> BeamSearchResult:
        g = self.dataset.graphs.get(obs.scan)
        if g is None or obs.viewpoint not in g.index:
            raise ValueError(f"beam search: viewpoint {obs.viewpoint} of scan {obs.scan} is not on the map "
                             f"({self.dataset.split_dir})")
        episode = Episode(f"beam{obs.episode}", -obs.episode, obs.scan, (obs.viewpoint,), obs.heading, instruction)
        return beam_search(model, self.env, episode, words[0], words[1], self.cfg.beam_size, device)

    def choose(self, result: BeamSearchResult, speaker_log_probs=None) -> list[str]:
        if speaker_log_probs is not None and len(speaker_log_probs) != len(result.finished):
            raise ValueError(f"{len(speaker_log_probs)} critic scores for {len(result.finished)} hypotheses")
        best = result.finished[rerank(result.follower_log_probs(), speaker_log_probs, self.cfg.speaker_weight)]
        g = self.dataset.graph(result.episode.scan)
        return [g.ids[n] for n in best.nodes]


class Decider:
    def __init__(self, checkpoint: Path | None = None, mode: str = "greedy", seed: int = 0,
                 device: str = "cpu", planner: BeamPlanner | None = None) -> None:
        if mode not in ("greedy", "sample", "beam"):
            raise ValueError(f"decision mode {mode!r} is not 'greedy', 'sample' or 'beam'")
        if mode == "beam" and planner is None:
            raise ValueError("decision mode 'beam' needs a map to search (a BeamPlanner; map_data_dir)")
        self.device = torch.device(device)
        path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        model, self.vocab, blob = load_model(path, "navigator", Navigator, NavigatorConfig)
        self.model: Navigator = model.to(self.device).float().eval()
        self.feature_dim = int(blob["feature_dim"])
        self.checkpoint = path
        self.mode = mode
        self.generator = torch.Generator().manual_seed(seed)
        self.instruction: str | None = None
        self.key: str | None = None
        self.words: tuple[torch.Tensor, torch.Tensor] | None = None
        self.episode: _Episode | None = None
        self.waiting: Observation | None = None  # an observation whose instruction has not arrived yet
        self.unknown_words = (0, 0)  # (unknown, total) tokens of the current instruction
        self.planner = planner
        self.pending: tuple[Observation, BeamSearchResult] | None = None  # beam mode: awaiting critic scores
        self.notice: str | None = None  # something the node should report (the plan was abandoned)
        if planner is not None and planner.dataset.feature_dim != self.feature_dim:
            raise ValueError(f"beam map {planner.dataset.feature_file} has features of dimension "
                             f"{planner.dataset.feature_dim}; the navigator ({path}) expects {self.feature_dim}")

    @torch.no_grad()
    def set_instruction(self, text: str) -> MoveCommand | None:
        """A new instruction (raises InstructionError if unusable); answers a waiting observation."""
        text = normalize_instruction(text)
        if text == self.instruction:
            return None
        self.instruction, self.key = text, instruction_key(text)
        tokens, lengths = self.vocab.batch([text])
        ids = tokens[0, : lengths[0] - 1]
        self.unknown_words = (int((ids == UNK).sum()), len(ids))
        self.words = self.model.encode(torch.from_numpy(tokens).to(self.device), torch.from_numpy(lengths))
        self.episode = None  # start over cleanly
        self.pending = None
        waiting, self.waiting = self.waiting, None
        if waiting is not None and waiting.instruction_key == self.key:
            return self.decide(waiting)
        return None

    @torch.no_grad()
    def decide(self, obs: Observation) -> MoveCommand | None:
        """The move for an observation; None while its instruction has not arrived. Raises ValueError."""
        if obs.feature_dim != self.feature_dim:
            raise ValueError(f"observation has features of dimension {obs.feature_dim}; the navigator "
                             f"({self.checkpoint}) expects {self.feature_dim}")
        if obs.instruction_key != self.key:
            self.waiting = obs
            return None
        ep = self.episode
        if ep is not None and ep.serial == obs.episode and ep.last_move is not None \
                and obs.step == ep.last_move.step:
            return ep.last_move  # the simulator re-sent an observation: answer it the same way again
        if ep is None or ep.serial != obs.episode:
            if obs.step != 0:
                raise ValueError(f"observation joins episode {obs.episode} at step {obs.step}; waiting for the next "
                                 "episode")
            ep = self.episode = _Episode(obs.episode, 0, self.model.init_state(1, self.device),
                                         torch.zeros(1, self.model.cfg.input_dim, device=self.device))
        elif obs.step != ep.step:
            raise ValueError(f"observation for step {obs.step} of episode {obs.episode}, expected step {ep.step}")
        if self.mode == "beam" and ep.plan is None:
            if self.pending is None or self.pending[0].episode != obs.episode:
                self.pending = (obs, self.planner.search(self.model, obs, self.instruction, self.words, self.device))
            return None  # the node asks the critic to score the hypotheses, then calls complete_plan
        pano = np.concatenate([obs.panorama, view_orientation(obs.heading, obs.elevation)], axis=1)
        cands = np.zeros((1 + len(obs.candidates), self.model.cfg.input_dim), np.float32)
        for i, c in enumerate(obs.candidates):
            cands[1 + i] = c.feature
        pano_t = torch.from_numpy(pano).unsqueeze(0).to(self.device)
        cand_t = torch.from_numpy(cands).unsqueeze(0).to(self.device)
        mask = torch.ones(1, len(cands), dtype=torch.bool, device=self.device)
        logits, ep.state = self.model.step(*self.words, pano_t, cand_t, mask, ep.prev, ep.state)
        if self.mode == "sample":
            action = int(torch.multinomial(torch.softmax(logits, 1), 1, generator=self.generator))
        else:
            action = int(logits.argmax(1))
        if ep.plan:
            action = self._planned_action(ep, obs, action)
        ep.prev = cand_t[:, action]
        ep.step += 1
        ep.last_move = MoveCommand(obs.episode, obs.step, action)
        return ep.last_move

    def scoring_request(self) -> list[tuple[np.ndarray, np.ndarray, str]]:
        """Beam mode: (panoramas, actions, instruction) of each finished hypothesis, for the critic."""
        return self.pending[1].critic_items() if self.pending else []

    @torch.no_grad()
    def complete_plan(self, speaker_log_probs=None) -> MoveCommand | None:
        """Choose the path (by the critic's log p(X | tau) when given) and answer the waiting observation."""
        if self.pending is None:
            return None
        obs, result = self.pending
        ep = self.episode
        if ep is None or ep.serial != obs.episode:
            self.pending = None
            return None  # a new instruction or episode arrived meanwhile
        plan = self.planner.choose(result, speaker_log_probs)  # a ValueError leaves the search pending
        self.pending = None
        ep.plan = plan
        return self.decide(obs)

    def _planned_action(self, ep: _Episode, obs: Observation, greedy: int) -> int:
        if obs.step < len(ep.plan) and ep.plan[obs.step] == obs.viewpoint:
            if obs.step == len(ep.plan) - 1:
                return 0  # STOP at the chosen path's end
            for i, c in enumerate(obs.candidates):
                if c.viewpoint == ep.plan[obs.step + 1]:
                    return 1 + i
        self.notice = (f"episode {obs.episode}: the world does not match the beam map at step {obs.step} "
                       f"({obs.viewpoint}); deciding greedily from here")
        ep.plan = []
        return greedy
