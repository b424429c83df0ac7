"""The navigator node's ROS-free core: turns observations into decisions with a loaded navigator.

Owns per-episode state (encoded instruction, trajectory LSTM state, previous action) and which
episode it serves: the one the simulator announced (`announce`, from the latched `episode` topic),
with the instruction the announcement carries. An observation of any other episode is held, not
answered (it may have overtaken its announcement; if none follows, the node reports it), so a stray
or forged observation cannot take the navigator away from the live episode. An announced instruction
with too few words in the vocabulary (`min_known_share`) is refused: its observations are answered
with the REFUSE move. Greedy by default; sampling as an option; or critic-reranked beam search over a
pre-explored map (`BeamPlanner`): at the first observation of an episode the decider searches and
returns a decision that waits for the critic's scores of the finished hypotheses (`Decision.scoring`);
`complete_plan` takes the scores, and the decider then walks the chosen path, falling back to greedy
decisions if the world does not match the map.

Every entry point returns a `Decision`: the move to publish (if any), why there is none yet, the
scoring request to send, and what to report. The node acts on it and holds no decider state.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from rcm_core.beam_search import BeamConfig, BeamSearchResult, beam_search, rerank
from rcm_core.checkpoint import load_model
from rcm_core.conventions import MIN_KNOWN_SHARE, STOP
from rcm_core.dataset import Episode, R2RDataset
from rcm_core.env import BatchObservation, PanoramicEnv
from rcm_core.model import EncodedInstruction, Navigator, NavigatorConfig, resolve_device
from rcm_core.rollout import observation_tensors
from rcm_core.vocabulary import coverage
from rcm_interfaces_py.messages import (
    REFUSE,
    REFUSE_UNKNOWN_WORDS,
    EpisodeStart,
    MoveCommand,
    Observation,
    instruction_key,
    normalize_instruction,
)

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "assets" / "navigator_default.pt"
WAIT_EPISODE = "episode"  # Decision.waiting: the observation's episode has not been announced
WAIT_CRITIC = "critic"  # Decision.waiting: beam mode needs the critic's scores of its hypotheses


@dataclass(frozen=True)
class ScoringRequest:
    """Beam mode: the finished hypotheses of one search, to be scored by the critic. Its identity ties
    the critic's answer to the search it was asked for (`Decider.is_current`)."""

    observation: Observation
    result: BeamSearchResult

    def items(self) -> list[tuple[np.ndarray, np.ndarray, str]]:
        """(panoramas [T, 36, D+128], actions [T, D+128], instruction) of each finished hypothesis."""
        return self.result.critic_items()


@dataclass(frozen=True)
class Decision:
    move: MoveCommand | None = None  # publish this on cmd_move
    waiting: str | None = None  # WAIT_EPISODE or WAIT_CRITIC when there is no move yet
    scoring: ScoringRequest | None = None  # with WAIT_CRITIC: what to ask the critic to score
    notice: str | None = None  # worth reporting on `status` (a fallback, unknown words, a refusal)
    info: str | None = None  # worth logging (what a beam search did)


@dataclass
class _Episode:
    serial: int
    step: int
    state: tuple[torch.Tensor, ...]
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
        return beam_search(model, self.env, episode, words, self.cfg.beam_size, device)

    def choose(self, result: BeamSearchResult, speaker_log_probs=None) -> list[str]:
        if speaker_log_probs is not None and len(speaker_log_probs) != len(result.finished):
            raise ValueError(f"{len(speaker_log_probs)} critic scores for {len(result.finished)} hypotheses")
        best = result.finished[rerank(result.follower_log_probs(), speaker_log_probs, self.cfg.speaker_weight)]
        g = self.dataset.graph(result.episode.scan)
        return [g.ids[n] for n in best.nodes]


class Decider:
    def __init__(self, checkpoint: Path | None = None, mode: str = "greedy", seed: int = 0,
                 device: str = "cpu", planner: BeamPlanner | None = None,
                 min_known_share: float = MIN_KNOWN_SHARE) -> None:
        if mode not in ("greedy", "sample", "beam"):
            raise ValueError(f"decision mode {mode!r} is not 'greedy', 'sample' or 'beam'")
        if mode == "beam" and planner is None:
            raise ValueError("decision mode 'beam' needs a map to search (a BeamPlanner; map_data_dir)")
        self.device = resolve_device(device)
        path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        model, self.vocab, blob = load_model(path, "navigator", Navigator, NavigatorConfig)
        self.model: Navigator = model.to(self.device).float().eval()
        self.feature_dim = int(blob["feature_dim"])
        self.checkpoint = path
        self.mode = mode
        self.generator = torch.Generator().manual_seed(seed)
        self.min_known_share = min_known_share
        self.live: EpisodeStart | None = None  # the announced episode served
        self.instruction: str | None = None  # its instruction, normalised
        self.key: str | None = None
        self.refusal: str | None = None  # why the live episode's instruction is refused, if it is
        self.refusal_code = REFUSE  # the move that declines it: its code names the reason
        self.words: EncodedInstruction | None = None
        self.episode: _Episode | None = None
        self.held: Observation | None = None  # an observation of an episode not (yet) announced
        self.planner = planner
        self._scoring: ScoringRequest | None = None  # beam mode: the search awaiting critic scores
        if planner is not None and planner.dataset.feature_dim != self.feature_dim:
            raise ValueError(f"beam map {planner.dataset.feature_file} has features of dimension "
                             f"{planner.dataset.feature_dim}; the navigator ({path}) expects {self.feature_dim}")

    @torch.no_grad()
    def announce(self, episode: EpisodeStart) -> Decision:
        """The simulator's announcement of the episode it serves now (raises InstructionError for an
        unusable instruction text); answers a held observation of that episode."""
        text = normalize_instruction(episode.instruction)
        if self.live is not None and (episode.episode, text) == (self.live.episode, self.instruction):
            return Decision()  # the same announcement again (a reconnect)
        self.live, self.instruction, self.key = episode, text, instruction_key(text)
        self.episode = None  # start over cleanly
        self._scoring = None
        cov = coverage(self.vocab, text)
        self.refusal = cov.refusal(self.min_known_share)
        self.refusal_code = REFUSE if not cov.words else REFUSE_UNKNOWN_WORDS  # the reason, for the simulator
        if self.refusal is None:
            tokens, lengths = self.vocab.batch([text])
            self.words = self.model.encode(torch.from_numpy(tokens).to(self.device), torch.from_numpy(lengths))
            warning = cov.warning()
            note = f"episode {episode.episode} ({episode.instr_id}): {warning}" if warning else None
            # a user's words are worth a warning; a dataset's rare words only a log line
            notice, info = (note, None) if episode.free else (None, note)
        else:
            self.words = None
            notice = f"refusing episode {episode.episode} ({episode.instr_id}): {self.refusal}: {text[:80]!r}"
            info = None
        held, self.held = self.held, None
        if held is not None and held.episode == episode.episode:
            decision = self.decide(held)
            return replace(decision, notice=notice or decision.notice, info=info or decision.info)
        return Decision(notice=notice, info=info)

    @torch.no_grad()
    def decide(self, obs: Observation) -> Decision:
        """The decision for an observation. Raises ValueError for one that does not fit."""
        if obs.feature_dim != self.feature_dim:
            raise ValueError(f"observation has features of dimension {obs.feature_dim}; the navigator "
                             f"({self.checkpoint}) expects {self.feature_dim}")
        if self.live is None or obs.episode != self.live.episode:
            self.held = obs  # answered if its announcement follows; never while another episode is live
            return Decision(waiting=WAIT_EPISODE)
        if obs.instruction_key != self.key:
            raise ValueError(f"observation of episode {obs.episode} names instruction key {obs.instruction_key}; the "
                             f"episode was announced with key {self.key}")
        if self.refusal is not None:
            return Decision(MoveCommand(obs.episode, obs.step, self.refusal_code))
        ep = self.episode
        if ep is not None and ep.serial == obs.episode and ep.last_move is not None \
                and obs.step == ep.last_move.step:
            return Decision(ep.last_move)  # the simulator re-sent an observation: answer it the same way again
        if ep is None or ep.serial != obs.episode:
            if obs.step != 0:
                raise ValueError(f"observation joins episode {obs.episode} at step {obs.step}; waiting for the next "
                                 "episode")
            ep = self.episode = _Episode(obs.episode, 0, self.model.init_state(1, self.device),
                                         torch.zeros(1, self.model.cfg.input_dim, device=self.device))
        elif obs.step != ep.step:
            raise ValueError(f"observation for step {obs.step} of episode {obs.episode}, expected step {ep.step}")
        if self.mode == "beam" and ep.plan is None:
            if self._scoring is None or self._scoring.observation.episode != obs.episode:
                result = self.planner.search(self.model, obs, self.instruction, self.words, self.device)
                self._scoring = ScoringRequest(obs, result)
            return Decision(waiting=WAIT_CRITIC, scoring=self._scoring)
        batch = BatchObservation.single(obs.panorama, obs.heading, obs.elevation,
                                        [c.feature for c in obs.candidates], [c.viewpoint for c in obs.candidates],
                                        obs.viewpoint)
        pano_t, cand_t, mask = observation_tensors(batch, self.device)
        logits, ep.state = self.model.step(self.words, pano_t, cand_t, mask, ep.prev, ep.state)
        if self.mode == "sample":
            action = int(torch.multinomial(torch.softmax(logits, 1), 1, generator=self.generator))
        else:
            action = int(logits.argmax(1))
        notice = None
        if ep.plan:
            action, notice = self._planned_action(ep, obs, action)
        ep.prev = cand_t[:, action]
        ep.step += 1
        ep.last_move = MoveCommand(obs.episode, obs.step, action)
        return Decision(ep.last_move, notice=notice)

    def is_current(self, request: ScoringRequest | None) -> bool:
        """Whether `request` is still the search the decider waits on (not replaced by a new instruction or
        episode)."""
        return request is not None and request is self._scoring

    @torch.no_grad()
    def complete_plan(self, request: ScoringRequest, speaker_log_probs=None) -> Decision:
        """Choose the path of `request`'s search (by the critic's log p(X | tau) when given) and answer the
        observation that waited for it. Scores that do not fit the hypotheses raise ValueError and leave the
        search waiting."""
        if not self.is_current(request):
            return Decision()  # a new instruction or episode arrived meanwhile
        ep = self.episode
        if ep is None or ep.serial != request.observation.episode:
            self._scoring = None
            return Decision()
        plan = self.planner.choose(request.result, speaker_log_probs)
        self._scoring = None
        ep.plan = plan
        info = (f"beam: episode {request.observation.episode}: {len(request.result.finished)} hypotheses, "
                f"{len(request.result.expanded)} viewpoints expanded on the map, chosen path of "
                f"{len(plan) - 1} moves" + ("" if speaker_log_probs is not None else " (without the critic)"))
        return replace(self.decide(request.observation), info=info)

    def _planned_action(self, ep: _Episode, obs: Observation, greedy: int) -> tuple[int, str | None]:
        if obs.step < len(ep.plan) and ep.plan[obs.step] == obs.viewpoint:
            if obs.step == len(ep.plan) - 1:
                return STOP, None  # at the chosen path's end
            for i, c in enumerate(obs.candidates):
                if c.viewpoint == ep.plan[obs.step + 1]:
                    return 1 + i, None
        ep.plan = []
        return greedy, (f"episode {obs.episode}: the world does not match the beam map at step {obs.step} "
                        f"({obs.viewpoint}); deciding greedily from here")
