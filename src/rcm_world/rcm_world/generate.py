"""`rcm_world`: write a complete procedural R2R dataset (connectivity, splits, features, stats).

Owns the presets, the split design (train / val_seen on train houses, new paths; val_unseen / test
on disjoint houses), path sampling (shortest paths of 4-7 edges and 5-20 m), the on-disk writing in
the genuine formats, and the statistics printed next to R2R's. Deterministic in the seed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from rcm_core.conventions import SPLITS
from rcm_core.errors import DataError
from rcm_core.graph import NavGraph
from rcm_core.r2r_io import (
    PathRecord,
    ViewpointRecord,
    write_connectivity,
    write_hdf5_features,
    write_split,
    write_tsv_features,
)

from .appearance import format_probe, room_type_probe, standardise_per_house
from .grounding import format_grounding, tokens
from .grounding import measure as measure_grounding
from .instructions import write_instructions
from .layout import House, LayoutConfig, build_house
from .render import FeatureEncoder, RenderConfig, render_house

R2R_STATS = {"houses": 90, "viewpoints_per_house": 117, "mean_degree": 4.1, "edge_length_m": 2.25,
             "path_edges": 4.9, "path_length_m": 9.9, "words_per_instruction": 29.0, "vocab_min5_train": 1000}
_BASE62 = "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"


@dataclass(frozen=True)
class PathLimits:
    """R2R's path shape: shortest paths of 4-7 edges and 5-20 m."""

    min_edges: int = 4
    max_edges: int = 7
    min_length: float = 5.0
    max_length: float = 20.0


@dataclass(frozen=True)
class WorldPreset:
    name: str
    train_houses: int
    unseen_houses: int  # val_unseen houses; test gets as many more
    train_paths_per_house: int
    val_seen_paths_per_house: int
    unseen_paths_per_house: int
    render: RenderConfig = field(default_factory=RenderConfig)
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    extra_train_houses: int = 0  # more training houses, drawn after the unseen ones so those stay the same
    extra_unseen_houses: int = 0  # more val_unseen houses, drawn after every training house so those stay the same
    min_edges: int = 4
    max_edges: int = 7
    min_length: float = 5.0
    max_length: float = 20.0


MAX_EXTRA_TRAIN_HOUSES = 1000  # bounds the CLI override (each house takes about a second to generate)
MAX_EXTRA_UNSEEN_HOUSES = 1000
MAX_TRAIN_PATHS_PER_HOUSE = 4096  # bounds the CLI override (432 per house writes 31104 instructions in 47 s)
PRESETS = {
    # world v5: v4 and 38 more val_unseen houses, 792 val_unseen paths, R2R's 783 (v4's 108 paths could
    # not tell a gain of 5 points from none); every house of v4 is as it was. v4: 216 training paths per
    # house, 15552 instructions, R2R's training-set size (14025); v3 had 72, v2 24. The houses and
    # features are v2's; what each version changed is measured in docs/experiments.md
    "default": WorldPreset("default", train_houses=24, unseen_houses=6, train_paths_per_house=216,
                           val_seen_paths_per_house=4, unseen_paths_per_house=18, extra_unseen_houses=38),
    "tiny": WorldPreset("tiny", train_houses=3, unseen_houses=1, train_paths_per_house=6,
                        val_seen_paths_per_house=2, unseen_paths_per_house=4,
                        render=RenderConfig(feature_dim=32, hidden_dim=64),
                        layout=LayoutConfig(footprint_area=(70.0, 100.0), two_floor_area=(55.0, 70.0))),
}


def house_plan(preset: WorldPreset) -> list[tuple[int, str]]:
    """(house index, split role) of every house, in the order they are written. A house's index fixes
    its layout, features and paths, so the extra training houses come after the unseen ones, and the
    extra val_unseen houses start past the room the extra training houses may take: adding either
    leaves every other house, path and instruction as it was."""
    base = preset.train_houses + 2 * preset.unseen_houses
    first_extra_unseen = base + MAX_EXTRA_TRAIN_HOUSES
    roles = (["train"] * preset.train_houses + ["val_unseen"] * preset.unseen_houses
             + ["test"] * preset.unseen_houses + ["train"] * preset.extra_train_houses)
    return list(enumerate(roles)) + [(first_extra_unseen + k, "val_unseen") for k in range(preset.extra_unseen_houses)]


def scan_id(seed: int, index: int) -> str:
    digest = int(hashlib.sha1(f"rcm-world/{seed}/{index}".encode()).hexdigest(), 16)
    chars = []
    for _ in range(11):  # Matterport scan ids are 11 base62 characters
        digest, r = divmod(digest, 62)
        chars.append(_BASE62[r])
    return "".join(chars)


def viewpoint_id(scan: str, index: int) -> str:
    return hashlib.md5(f"{scan}/{index}".encode()).hexdigest()


def connectivity_records(house: House) -> list[ViewpointRecord]:
    nb = house.neighbors()
    n = len(house.viewpoints)
    out = []
    for v in house.viewpoints:
        unob = [False] * n
        for j in nb[v.idx]:
            unob[j] = True
        vis = [u or house.viewpoints[j].room == v.room for j, u in enumerate(unob)]
        out.append(ViewpointRecord(viewpoint_id(house.scan, v.idx), tuple(float(x) for x in v.position),
                                   v.included, tuple(unob), tuple(vis), 1.5))
    return out


def sample_paths(graph: NavGraph, rng: np.random.Generator, count: int, preset: WorldPreset | PathLimits,
                 taken: set[tuple[int, int]]) -> list[tuple[list[int], float]]:
    """`count` shortest paths (graph indices) with 4-7 edges and 5-20 m, never reusing a (start, goal)."""
    dist = graph.distances
    out = []
    for _ in range(count * 50):
        if len(out) == count:
            break
        s = int(rng.integers(len(graph)))
        goals = [g for g in np.flatnonzero((dist[s] >= preset.min_length) & (dist[s] <= preset.max_length))
                 if (s, int(g)) not in taken]
        rng.shuffle(goals)
        for g in goals[:8]:
            path = graph.shortest_path(s, int(g))
            if preset.min_edges <= len(path) - 1 <= preset.max_edges:
                taken.add((s, int(g)))
                out.append((path, float(dist[s, g])))
                break
    return out


def scene_record(house: House) -> dict:
    """Human-readable scene annotation (rooms, doors, objects, viewpoint rooms) for drawings and debugging."""
    from .lexicon import CATEGORIES
    return {
        "scan": house.scan, "floors": house.floors,
        "rooms": [{"index": r.idx, "floor": r.floor, "region": r.region, "bounds": [r.x0, r.y0, r.x1, r.y1],
                   "floor_type": r.floor_type} for r in house.rooms],
        "doors": [{"rooms": list(d.rooms), "xy": [d.x, d.y], "vertical": d.vertical} for d in house.doors],
        "objects": [{"category": CATEGORIES[o.category].name, "colour": o.colour, "material": o.material,
                     "size": o.size, "style": o.style, "xyz": o.position.round(3).tolist(), "room": o.room}
                    for o in house.objects],
        "viewpoints": {viewpoint_id(house.scan, v.idx): {"room": v.room, "door": v.door, "stair": v.stair}
                       for v in house.viewpoints},
    }


def generate(out_dir: Path, preset: WorldPreset, seed: int = 0, feature_format: str = "tsv",
             verbose: bool = True) -> dict:
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    (out_dir / "connectivity").mkdir(parents=True, exist_ok=True)
    (out_dir / "img_features").mkdir(exist_ok=True)
    (out_dir / "scenes").mkdir(exist_ok=True)
    for old in (out_dir / "img_features").iterdir():
        old.unlink()
    encoder = FeatureEncoder(preset.render)
    plan_of_houses = house_plan(preset)
    roles = [role for _, role in plan_of_houses]
    splits: dict[str, list[PathRecord]] = {s: [] for s in SPLITS}
    features = []
    scans, graphs, houses, house_features = [], [], [], []
    path_id = 0
    episodes: list[tuple[int, list[int], float, list[str]]] = []  # for the grounding figures
    for pos, (i, role) in enumerate(plan_of_houses):
        scan = scan_id(seed, i)
        rng = np.random.default_rng([seed, i])
        lang_rng = np.random.default_rng([seed, i, 2])  # its own stream: rewording never moves a path
        house = build_house(scan, rng, preset.layout)
        records = connectivity_records(house)
        write_connectivity(out_dir / "connectivity" / f"{scan}_connectivity.json", records)
        (out_dir / "scenes" / f"{scan}.json").write_text(json.dumps(scene_record(house)))
        graph = NavGraph.from_records(scan, records)
        feats = render_house(house, encoder, np.random.default_rng([seed, i, 1]))
        features += [(scan, records[k].image_id, feats[k]) for k in range(len(records))]
        house_features.append(feats)
        taken: set[tuple[int, int]] = set()
        plan = [("train", preset.train_paths_per_house), ("val_seen", preset.val_seen_paths_per_house)] \
            if role == "train" else [(role, preset.unseen_paths_per_house)]
        house_index = {vid: k for k, vid in enumerate(r.image_id for r in records)}
        for split, count in plan:
            for path, dist in sample_paths(graph, rng, count, preset, taken):
                vids = [graph.ids[k] for k in path]
                heading = float(rng.uniform(0, 2 * np.pi))
                instr = write_instructions(house, [house_index[v] for v in vids], heading, lang_rng)
                splits[split].append(PathRecord(path_id, scan, tuple(vids), heading, tuple(instr), round(dist, 4)))
                episodes.append((pos, path, heading, instr))  # its place in `houses`
                path_id += 1
        scans.append(scan)
        graphs.append(graph)
        houses.append(house)
    (out_dir / "connectivity" / "scans.txt").write_text("\n".join(scans) + "\n")
    for split, recs in splits.items():
        write_split(out_dir / f"R2R_{split}.json", recs)
    dim = preset.render.feature_dim
    if feature_format == "tsv":
        write_tsv_features(out_dir / "img_features" / f"procedural-D{dim}.tsv", features)
    elif feature_format == "hdf5":
        write_hdf5_features(out_dir / "img_features" / f"procedural-D{dim}.h5", features)
    else:
        raise ValueError(f"feature format {feature_format!r} is not tsv or hdf5")
    stats = world_stats(graphs, houses, splits, roles)
    stats["preset"] = preset.name
    stats["seed"] = seed
    stats["feature_dim"] = dim
    stats["generation_seconds"] = round(time.perf_counter() - t0, 2)
    t1 = time.perf_counter()  # measured after the files are written; its own rng, so the data do not depend on it
    stats["instruction_grounding"] = measure_grounding(houses, graphs, episodes, preset,
                                                       np.random.default_rng([seed, 7919]))
    stats["grounding_seconds"] = round(time.perf_counter() - t1, 2)
    stats["appearance_probe"] = room_type_probe(houses, house_features, roles, np.random.default_rng([seed, 7920]))
    stats["appearance_probe_standardised"] = room_type_probe(houses, [standardise_per_house(f) for f in house_features],
                                                             roles, np.random.default_rng([seed, 7920]))
    stats["config"] = asdict(preset)
    (out_dir / "stats.json").write_text(json.dumps(stats, indent=1))
    if verbose:
        print(format_stats(stats))
        print(format_grounding(stats["instruction_grounding"]))
        print(format_probe(stats["appearance_probe"]))
        print("features standardised per house: " + format_probe(stats["appearance_probe_standardised"]))
    return stats


def world_stats(graphs: list[NavGraph], houses: list[House], splits: dict[str, list[PathRecord]],
                roles: list[str]) -> dict:
    from .lexicon import CATEGORIES
    sizes = [len(g) for g in graphs]
    degrees = [len(nb) for g in graphs for nb in g.neighbors]
    edges = [g.edge_length(i, j) for g in graphs for i, nb in enumerate(g.neighbors) for j in nb if j > i]
    recs = [r for rs in splits.values() for r in rs]
    words = [len(t.split()) for r in recs for t in r.instructions]
    train_tokens = Counter(w for r in splits["train"] for t in r.instructions for w in tokens(t))
    all_tokens = Counter(w for r in recs for t in r.instructions for w in tokens(t))
    regions = Counter(r.region for h in houses for r in h.rooms)
    return {
        "houses": len(graphs), "houses_per_role": dict(Counter(roles)),
        "two_floor_houses": sum(h.floors == 2 for h in houses),
        "viewpoints": sum(sizes), "viewpoints_per_house": float(np.mean(sizes)),
        "viewpoints_per_house_range": [min(sizes), max(sizes)],
        "excluded_viewpoints": sum(not v.included for h in houses for v in h.viewpoints),
        "mean_degree": float(np.mean(degrees)), "edge_length_m": float(np.mean(edges)),
        "paths": {s: len(r) for s, r in splits.items()},
        "instructions": {s: 3 * len(r) for s, r in splits.items()},
        "path_edges": float(np.mean([len(r.path) - 1 for r in recs])),
        "path_length_m": float(np.mean([r.distance for r in recs])),
        "words_per_instruction": float(np.mean(words)),
        "words_per_instruction_range": [min(words), max(words)],
        "vocab_all": len(all_tokens), "vocab_train": len(train_tokens),
        "vocab_min5_train": sum(c >= 5 for c in train_tokens.values()),
        "region_types": len(regions), "regions": dict(regions.most_common()),
        "object_categories": len({CATEGORIES[o.category].name for h in houses for o in h.objects}),
        "objects": sum(len(h.objects) for h in houses),
    }


def format_stats(s: dict) -> str:
    rows = [("houses", s["houses"], R2R_STATS["houses"]),
            ("viewpoints per house", f"{s['viewpoints_per_house']:.1f}", R2R_STATS["viewpoints_per_house"]),
            ("mean degree", f"{s['mean_degree']:.2f}", R2R_STATS["mean_degree"]),
            ("edge length (m)", f"{s['edge_length_m']:.2f}", R2R_STATS["edge_length_m"]),
            ("path edges", f"{s['path_edges']:.2f}", R2R_STATS["path_edges"]),
            ("path length (m)", f"{s['path_length_m']:.2f}", R2R_STATS["path_length_m"]),
            ("words per instruction", f"{s['words_per_instruction']:.1f}", R2R_STATS["words_per_instruction"]),
            ("vocabulary (train, count >= 5)", s["vocab_min5_train"], R2R_STATS["vocab_min5_train"]),
            ("vocabulary (all words)", s["vocab_all"], "-"),
            ("region types / object categories", f"{s['region_types']} / {s['object_categories']}", "27 / -"),
            ("instructions train/val_seen/val_unseen/test",
             "/".join(str(s["instructions"][k]) for k in SPLITS),
             "14025/1020/2349/4173")]
    lines = [f"{'statistic':<46}{'this world':>18}{'R2R':>22}"]
    lines += [f"{name:<46}{str(ours):>18}{str(ref):>22}" for name, ours, ref in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rcm_world", description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=sorted(PRESETS), default="default")
    ap.add_argument("--out", type=Path, required=True, help="output data directory")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--feature-dim", type=int, default=None, help="override the preset's D (e.g. 2048)")
    ap.add_argument("--train-paths-per-house", type=int, default=None,
                    help="override the preset's training paths per house (216 in default; val_seen is redrawn)")
    ap.add_argument("--extra-train-houses", type=int, default=None,
                    help="training houses beyond the preset's (drawn after its unseen houses, which stay the same)")
    ap.add_argument("--extra-unseen-houses", type=int, default=None,
                    help="val_unseen houses beyond the first (38 in default; 0 writes world v4); other houses stay")
    ap.add_argument("--format", choices=("tsv", "hdf5"), default="tsv")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    preset = PRESETS[args.preset]
    # (option, value, lowest, highest, how it changes the preset)
    overrides = [
        ("--feature-dim", args.feature_dim, 1, 16384,
         lambda p, v: replace(p, render=replace(p.render, feature_dim=v))),
        ("--train-paths-per-house", args.train_paths_per_house, 1, MAX_TRAIN_PATHS_PER_HOUSE,
         lambda p, v: replace(p, train_paths_per_house=v)),
        ("--extra-train-houses", args.extra_train_houses, 0, MAX_EXTRA_TRAIN_HOUSES,
         lambda p, v: replace(p, extra_train_houses=v)),
        ("--extra-unseen-houses", args.extra_unseen_houses, 0, MAX_EXTRA_UNSEEN_HOUSES,
         lambda p, v: replace(p, extra_unseen_houses=v)),
    ]
    for option, value, lo, hi, apply in overrides:
        if value is None:
            continue
        if not lo <= value <= hi:
            print(f"rcm_world: {option} {value} is outside {lo}..{hi}", file=sys.stderr)
            return 2
        preset = apply(preset, value)
    try:
        generate(args.out, preset, args.seed, args.format, verbose=not args.quiet)
    except (OSError, DataError, ValueError) as e:
        print(f"rcm_world: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
