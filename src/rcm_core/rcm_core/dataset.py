"""An R2R-format dataset on disk: scans, graphs, episodes of the splits, panoramic features.

Owns the cross-file consistency checks (a path through a non-edge, an unknown scan or viewpoint, a
viewpoint with no features) and the directory conventions. The same class serves the procedural
world and a user's real R2R files; only the paths differ.

Layout (what `rcm_world` writes; real data can name each part separately):
    <data_dir>/connectivity/scans.txt, <scan>_connectivity.json
    <data_dir>/R2R_<split>.json
    <data_dir>/img_features/*.tsv | *.h5   (one file)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .conventions import NUM_VIEWS
from .errors import DataError
from .graph import NavGraph
from .r2r_io import PathRecord, iter_features, read_scans, read_split, split_path


@dataclass(frozen=True)
class Episode:
    """One instruction of a path (`instr_id = f"{path_id}_{k}"`)."""

    instr_id: str
    path_id: int
    scan: str
    path: tuple[str, ...]
    heading: float
    instruction: str

    @property
    def start(self) -> str:
        return self.path[0]

    @property
    def goal(self) -> str | None:
        """Last viewpoint of the reference path; None for a split that carries only the start."""
        return self.path[-1] if len(self.path) > 1 else None


def episodes_of(records: list[PathRecord]) -> list[Episode]:
    return [Episode(f"{r.path_id}_{k}", r.path_id, r.scan, r.path, r.heading, text)
            for r in records for k, text in enumerate(r.instructions)]


def find_feature_file(data_dir: Path) -> Path:
    folder = Path(data_dir) / "img_features"
    files = sorted([*folder.glob("*.tsv"), *folder.glob("*.h5"), *folder.glob("*.hdf5")])
    if len(files) != 1:
        raise DataError(folder, "", f"expected exactly one .tsv/.h5 feature file, found {len(files)}; "
                        "name one explicitly")
    return files[0]


class R2RDataset:
    """Graphs, episodes and features, loaded for the scans the requested splits use."""

    def __init__(self, data_dir: Path | None = None, splits: tuple[str, ...] = ("train",), *,
                 connectivity_dir: Path | None = None, split_dir: Path | None = None,
                 feature_file: Path | None = None, load_features: bool = True) -> None:
        if data_dir is None and (connectivity_dir is None or split_dir is None):
            raise ValueError("give data_dir or both connectivity_dir and split_dir")
        self.connectivity_dir = Path(connectivity_dir or Path(data_dir) / "connectivity")
        self.split_dir = Path(split_dir or data_dir)
        self.all_scans = read_scans(self.connectivity_dir)
        self.graphs: dict[str, NavGraph] = {}
        self.splits: dict[str, list[Episode]] = {}
        self.feature_file: Path | None = None
        self.features: np.ndarray | None = None  # [num_viewpoints, 36, D]
        self.feature_index: dict[tuple[str, str], int] = {}
        for split in splits:
            self.add_split(split)
        if load_features:
            self.load_features(Path(feature_file) if feature_file else find_feature_file(data_dir))

    @property
    def feature_dim(self) -> int:
        if self.features is None:
            raise RuntimeError("features not loaded")
        return int(self.features.shape[2])

    def graph(self, scan: str) -> NavGraph:
        if scan not in self.graphs:
            if scan not in self.all_scans:
                raise KeyError(f"scan {scan!r} is not listed in {self.connectivity_dir / 'scans.txt'}")
            self.graphs[scan] = NavGraph.load(self.connectivity_dir, scan)
        return self.graphs[scan]

    def add_split(self, split: str) -> list[Episode]:
        path = split_path(self.split_dir, split)
        records = read_split(path)
        known = set(self.graphs)
        scans = set(self.all_scans)
        for i, r in enumerate(records):
            where = f"entry {i} (path_id {r.path_id})"
            if r.scan not in scans:
                raise DataError(path, where, f"scan {r.scan!r} is not in scans.txt")
            g = self.graph(r.scan)
            for v in r.path:
                if v not in g.index:
                    raise DataError(path, where, f"viewpoint {v!r} is not an included viewpoint of {r.scan}")
            for a, b in zip(r.path, r.path[1:]):
                if a != b and not g.is_edge(g.index[a], g.index[b]):
                    raise DataError(path, where, f"path steps {a} -> {b}, which are not joined by an edge")
        self.splits[split] = episodes_of(records)
        if self.feature_file is not None and set(self.graphs) - known:
            self.load_features(self.feature_file)  # the new split's scans need their features too
        return self.splits[split]

    def load_features(self, feature_file: Path) -> None:
        wanted = set(self.graphs)
        rows, index = [], {}
        for scan, vp, feat in iter_features(feature_file):
            if scan in wanted and (scan, vp) not in index:
                if rows and feat.shape != rows[0].shape:
                    raise DataError(feature_file, f"{scan}_{vp}", f"shape {feat.shape} differs from {rows[0].shape}")
                index[(scan, vp)] = len(rows)
                rows.append(feat)
        self.feature_file = Path(feature_file)
        self.features = np.stack(rows) if rows else np.zeros((0, NUM_VIEWS, 1), np.float32)
        self.feature_index = index
        self._check_features(feature_file, list(self.graphs))

    def _check_features(self, where_file: Path, scans: list[str]) -> None:
        for scan in dict.fromkeys(scans):
            for vp in self.graph(scan).ids:
                if (scan, vp) not in self.feature_index:
                    raise DataError(self.feature_file or where_file, f"{scan}_{vp}",
                                    "no features for this included viewpoint")

    def panorama(self, scan: str, vp: str) -> np.ndarray:
        return self.features[self.feature_index[(scan, vp)]]
