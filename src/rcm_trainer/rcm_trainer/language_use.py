"""Does a navigator read its instruction? The language-use check run for every trained row.

For one split, with one walker (anything that runs episodes in an environment and returns R2R
results):
- SR with each episode's own instruction;
- SR when each episode is given the instruction of another path from the same house (same start and
  heading, scored against its own goal): a walker that ignores the words scores the same;
- SR with the visual features zeroed (panoramas and candidates keep only their orientation), the
  unimodal "no vision" baseline of Thomason et al. (NAACL 2019, "Shifting the Baseline");
- which words it reads: SR when every name of a room or an object (the world's lexicon, e.g. "master
  bedroom", "bedside table") is replaced by a name of another room type or object category, the rest
  of the sentence kept (`swapped_names`), and SR with "left" and "right" exchanged (`mirrored_turns`).
  A walker that follows only the turns loses nothing to the first; one that follows only the names
  loses nothing to the second. On real R2R the lexicon's names that occur (kitchen, bedroom, stairs,
  ...) are swapped;
- the share of paths whose instructions all give one trajectory.
A navigator whose own-instruction SR is not clearly above its other-path SR is not using the language.
"""

from __future__ import annotations

import copy
import re
from collections import defaultdict
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from rcm_core.dataset import Episode, R2RDataset
from rcm_core.env import PanoramicEnv
from rcm_core.metrics import evaluate, parse_results
from rcm_core.model import Navigator
from rcm_core.panorama_keys import PanoramaKeyCache

from .context import Context
from .word_classes import LEFT_RIGHT, swap_names

Walker = Callable[[PanoramicEnv, list[Episode]], list[dict]]


def other_path_instructions(episodes: list[Episode], rng: np.random.Generator) -> list[Episode]:
    """Each episode with the instruction of a random episode of another path in the same house (kept
    as is where its house has no other path)."""
    by_scan: dict[str, list[Episode]] = defaultdict(list)
    for e in episodes:
        by_scan[e.scan].append(e)
    out = []
    for e in episodes:
        others = [o for o in by_scan[e.scan] if o.path_id != e.path_id]
        text = others[int(rng.integers(len(others)))].instruction if others else e.instruction
        out.append(replace(e, instruction=text))
    return out


MIRROR = {"left": "right", "right": "left"}


def swapped_names(episodes: list[Episode], rng: np.random.Generator) -> list[Episode]:
    return [replace(e, instruction=swap_names(e.instruction, rng)) for e in episodes]


def mirrored_turns(episodes: list[Episode]) -> list[Episode]:
    """Each instruction with "left" and "right" exchanged (the case of the first letter kept)."""
    def flip(m: re.Match) -> str:
        word = MIRROR[m.group(0).lower()]
        return word.capitalize() if m.group(0)[0].isupper() else word
    return [replace(e, instruction=LEFT_RIGHT.sub(flip, e.instruction)) for e in episodes]


def without_vision(dataset: R2RDataset) -> R2RDataset:
    """The same dataset (graphs, episodes) with every image feature zeroed."""
    blind = copy.copy(dataset)
    blind.features = np.zeros_like(dataset.features)
    return blind


def one_trajectory_share(results: list[dict]) -> float:
    """The share of paths (instructions grouped by path id) whose trajectories are all the same."""
    by_path: dict[str, set] = defaultdict(set)
    for r in results:
        by_path[r["instr_id"].rsplit("_", 1)[0]].add(tuple(t[0] for t in r["trajectory"]))
    return float(np.mean([len(trajs) == 1 for trajs in by_path.values()])) if by_path else float("nan")


def language_use(walk: Walker, dataset: R2RDataset, split: str, seed: int = 0) -> dict[str, float]:
    """The figures of the module docstring for `walk` on `split` (SR as fractions)."""
    episodes = dataset.splits[split]

    def success(results: list[dict]) -> float:
        return evaluate(parse_results(None, results), dataset, split)[0]["success"]

    own = walk(PanoramicEnv(dataset), episodes)
    other = walk(PanoramicEnv(dataset), other_path_instructions(episodes, np.random.default_rng(seed)))
    blind = walk(PanoramicEnv(without_vision(dataset)), episodes)
    names = walk(PanoramicEnv(dataset), swapped_names(episodes, np.random.default_rng(seed)))
    turns = walk(PanoramicEnv(dataset), mirrored_turns(episodes))
    return {"sr_own": success(own), "sr_other_path": success(other), "sr_no_vision": success(blind),
            "sr_names_swapped": success(names), "sr_turns_mirrored": success(turns),
            "paths_one_trajectory": one_trajectory_share(own), "episodes": len(episodes)}


def navigator_walker(ctx: Context, model: Navigator) -> Walker:
    """Greedy decoding with `model`, as the trainer evaluates it (`Context.evaluate_navigator`), for one
    language check: its walks share one panorama-key cache, so the model's weights must not change
    while the walker is used. The own, other-path, swapped-name and mirrored-turn walks meet the same
    houses' states; the zeroed features' table starts the cache over."""
    was = model.training
    cache = PanoramaKeyCache(model.eval())
    model.train(was)
    return lambda env, episodes: ctx.evaluate_navigator(model, None, episodes=episodes, env=env, key_cache=cache)[1]
