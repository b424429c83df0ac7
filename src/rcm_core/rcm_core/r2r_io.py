"""Readers and writers for the genuine R2R / Matterport3DSimulator file formats.

Owns: `connectivity/<scan>_connectivity.json`, `connectivity/scans.txt`, `R2R_<split>.json`, the
precomputed-feature TSV (base64 float32 [36, D]) and the HDF5 feature layout (one dataset per
`"{scan}_{viewpoint}"`). Every malformed input raises `DataError` naming the file and the item.
Formats: docs/r2r_formats.md.
"""

from __future__ import annotations

import base64
import binascii
import csv
import json
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .conventions import MAX_FEATURE_DIM, NUM_VIEWS
from .errors import DataError

TSV_FIELDS = ("scanId", "viewpointId", "image_w", "image_h", "vfov", "features")


@dataclass(frozen=True)
class ViewpointRecord:
    """One entry of a connectivity file."""

    image_id: str
    position: tuple[float, float, float]
    included: bool
    unobstructed: tuple[bool, ...]
    visible: tuple[bool, ...]
    height: float


@dataclass(frozen=True)
class PathRecord:
    """One entry of `R2R_<split>.json`."""

    path_id: int
    scan: str
    path: tuple[str, ...]
    heading: float
    instructions: tuple[str, ...]
    distance: float | None


def _load_json(path: Path) -> object:
    if not path.is_file():
        raise DataError(path, "", "file not found")
    try:
        with path.open("r", encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise DataError(path, f"line {e.lineno} column {e.colno}", f"bad JSON: {e.msg}") from None
    except UnicodeDecodeError as e:
        raise DataError(path, f"byte {e.start}", "not UTF-8 text") from None


def read_scans(connectivity_dir: Path) -> list[str]:
    path = Path(connectivity_dir) / "scans.txt"
    if not path.is_file():
        raise DataError(path, "", "file not found")
    scans = [line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    if not scans:
        raise DataError(path, "", "lists no scans")
    return scans


def connectivity_path(connectivity_dir: Path, scan: str) -> Path:
    return Path(connectivity_dir) / f"{scan}_connectivity.json"


def read_connectivity(path: Path) -> list[ViewpointRecord]:
    """Parse one connectivity file; checks shapes, types and the symmetry of `unobstructed`."""
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, list) or not data:
        raise DataError(path, "", "expected a non-empty JSON list of viewpoints")
    n = len(data)
    records: list[ViewpointRecord] = []
    seen: dict[str, int] = {}
    for i, entry in enumerate(data):
        where = f"entry {i}"
        if not isinstance(entry, dict):
            raise DataError(path, where, "expected an object")
        vid = entry.get("image_id")
        if not isinstance(vid, str) or not vid:
            raise DataError(path, where, "field 'image_id' missing or not a string")
        where = f"entry {i} (image_id {vid})"
        if vid in seen:
            raise DataError(path, where, f"duplicate image_id (also entry {seen[vid]})")
        seen[vid] = i
        pose = entry.get("pose")
        if not isinstance(pose, list) or len(pose) != 16 or not all(isinstance(x, (int, float)) for x in pose):
            raise DataError(path, where, "field 'pose' must be a list of 16 numbers")
        included = entry.get("included")
        if not isinstance(included, bool):
            raise DataError(path, where, "field 'included' missing or not a bool")
        lists = {}
        for key in ("unobstructed", "visible"):
            val = entry.get(key)
            if not isinstance(val, list) or len(val) != n or not all(isinstance(x, bool) for x in val):
                raise DataError(path, where, f"field '{key}' must be a list of {n} bools (one per entry)")
            lists[key] = tuple(val)
        height = entry.get("height", 1.5)
        if not isinstance(height, (int, float)):
            raise DataError(path, where, "field 'height' is not a number")
        records.append(ViewpointRecord(vid, (float(pose[3]), float(pose[7]), float(pose[11])), included,
                                       lists["unobstructed"], lists["visible"], float(height)))
    for i, rec in enumerate(records):
        for j, flag in enumerate(rec.unobstructed):
            if flag and not records[j].unobstructed[i]:
                raise DataError(path, f"entries {i} and {j} ({rec.image_id} -> {records[j].image_id})",
                                "asymmetric 'unobstructed': navigable one way only")
    return records


def write_connectivity(path: Path, records: list[ViewpointRecord]) -> None:
    out = []
    for r in records:
        x, y, z = r.position
        pose = [1.0, 0.0, 0.0, x, 0.0, 1.0, 0.0, y, 0.0, 0.0, 1.0, z, 0.0, 0.0, 0.0, 1.0]
        out.append({"image_id": r.image_id, "pose": pose, "included": r.included, "visible": list(r.visible),
                    "unobstructed": list(r.unobstructed), "height": r.height})
    Path(path).write_text(json.dumps(out))


def split_path(data_dir: Path, split: str) -> Path:
    return Path(data_dir) / f"R2R_{split}.json"


def read_split(path: Path) -> list[PathRecord]:
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, list):
        raise DataError(path, "", "expected a JSON list of paths")
    out: list[PathRecord] = []
    ids: set[int] = set()
    for i, e in enumerate(data):
        where = f"entry {i}"
        if not isinstance(e, dict):
            raise DataError(path, where, "expected an object")
        pid = e.get("path_id")
        if not isinstance(pid, int) or isinstance(pid, bool):
            raise DataError(path, where, "field 'path_id' missing or not an integer")
        where = f"entry {i} (path_id {pid})"
        if pid in ids:
            raise DataError(path, where, "duplicate path_id")
        ids.add(pid)
        scan = e.get("scan")
        if not isinstance(scan, str) or not scan:
            raise DataError(path, where, "field 'scan' missing or not a string")
        vps = e.get("path")
        if not isinstance(vps, list) or not vps or not all(isinstance(v, str) for v in vps):
            raise DataError(path, where, "field 'path' must be a non-empty list of viewpoint ids")
        heading = e.get("heading", 0.0)
        if not isinstance(heading, (int, float)) or isinstance(heading, bool):
            raise DataError(path, where, "field 'heading' is not a number")
        instrs = e.get("instructions")
        if not isinstance(instrs, list) or not instrs or not all(isinstance(s, str) for s in instrs):
            raise DataError(path, where, "field 'instructions' must be a non-empty list of strings")
        dist = e.get("distance")
        if dist is not None and (not isinstance(dist, (int, float)) or isinstance(dist, bool)):
            raise DataError(path, where, "field 'distance' is not a number")
        out.append(PathRecord(pid, scan, tuple(vps), float(heading), tuple(instrs),
                              None if dist is None else float(dist)))
    return out


def write_split(path: Path, records: Iterable[PathRecord]) -> None:
    out = [{"path_id": r.path_id, "scan": r.scan, "path": list(r.path), "heading": r.heading,
            "instructions": list(r.instructions), "distance": r.distance} for r in records]
    Path(path).write_text(json.dumps(out, indent=1))


# ---------------------------------------------------------------- features

def _decode_feature(path: Path, where: str, text: str) -> np.ndarray:
    try:
        raw = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise DataError(path, where, "field 'features' is not valid base64") from None
    if len(raw) == 0 or len(raw) % (4 * NUM_VIEWS):
        raise DataError(path, where, f"feature of {len(raw)} bytes is not 36 x D float32 values")
    dim = len(raw) // (4 * NUM_VIEWS)
    if dim > MAX_FEATURE_DIM:
        raise DataError(path, where, f"feature dimension {dim} exceeds the bound {MAX_FEATURE_DIM}")
    return np.frombuffer(raw, dtype=np.float32).reshape(NUM_VIEWS, dim)


def iter_tsv_features(path: Path) -> Iterator[tuple[str, str, np.ndarray]]:
    """Yield (scan, viewpoint, [36, D] float32) from a Matterport feature TSV; D is inferred."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "", "file not found")
    csv.field_size_limit(sys.maxsize)
    dim = None
    with path.open("r", newline="", encoding="ascii", errors="strict") as f:
        reader = csv.reader(f, delimiter="\t")
        try:
            for lineno, row in enumerate(reader, start=1):
                where = f"line {lineno}"
                if len(row) != len(TSV_FIELDS):
                    raise DataError(path, where, f"expected {len(TSV_FIELDS)} tab-separated fields "
                                    f"{TSV_FIELDS}, got {len(row)}")
                scan, vp = row[0], row[1]
                where = f"line {lineno} ({scan}_{vp})"
                feat = _decode_feature(path, where, row[5])
                if dim is None:
                    dim = feat.shape[1]
                elif feat.shape[1] != dim:
                    raise DataError(path, where, f"feature dimension {feat.shape[1]} differs from the "
                                    f"file's first row ({dim})")
                yield scan, vp, feat
        except UnicodeDecodeError:
            raise DataError(path, "", "not an ASCII TSV file") from None


def write_tsv_features(path: Path, items: Iterable[tuple[str, str, np.ndarray]]) -> None:
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f, delimiter="\t", lineterminator="\n")
        for scan, vp, feat in items:
            arr = np.ascontiguousarray(feat, dtype=np.float32)
            w.writerow([scan, vp, 640, 480, 60, base64.b64encode(arr.tobytes()).decode("ascii")])


def iter_hdf5_features(path: Path) -> Iterator[tuple[str, str, np.ndarray]]:
    """Yield (scan, viewpoint, [36, D]) from an HDF5 file with one dataset per `"{scan}_{viewpoint}"`."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise DataError(path, "", "file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DataError(path, "", f"not a readable HDF5 file ({e})") from None
    with f:
        dim = None
        for key in f.keys():
            ds = f[key]
            if "_" not in key:
                raise DataError(path, f"dataset {key!r}", "key is not '<scan>_<viewpoint>'")
            if not hasattr(ds, "shape") or len(ds.shape) != 2 or ds.shape[0] != NUM_VIEWS:
                raise DataError(path, f"dataset {key!r}", f"shape {getattr(ds, 'shape', None)} is not [36, D]")
            if ds.shape[1] > MAX_FEATURE_DIM:
                raise DataError(path, f"dataset {key!r}", f"feature dimension {ds.shape[1]} exceeds the bound")
            if dim is None:
                dim = ds.shape[1]
            elif ds.shape[1] != dim:
                raise DataError(path, f"dataset {key!r}", f"feature dimension {ds.shape[1]} differs from {dim}")
            scan, vp = key.split("_", 1)
            yield scan, vp, np.asarray(ds, dtype=np.float32)


def write_hdf5_features(path: Path, items: Iterable[tuple[str, str, np.ndarray]]) -> None:
    import h5py

    with h5py.File(path, "w") as f:
        for scan, vp, feat in items:
            f.create_dataset(f"{scan}_{vp}", data=np.asarray(feat, dtype=np.float32))


def iter_features(path: Path) -> Iterator[tuple[str, str, np.ndarray]]:
    """Dispatch on the file suffix: `.tsv` or `.h5`/`.hdf5`."""
    suffix = Path(path).suffix.lower()
    if suffix == ".tsv":
        return iter_tsv_features(path)
    if suffix in (".h5", ".hdf5"):
        return iter_hdf5_features(path)
    raise DataError(path, "", "unknown feature file type (expected .tsv, .h5 or .hdf5)")
