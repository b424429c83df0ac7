"""R2R readers, the graph and cross-file checks, on a hand-written dataset in the official formats."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import HAND_DIM, HAND_SCAN, hand_feature, vid, write_hand_dataset
from rcm_core.dataset import R2RDataset
from rcm_core.errors import DataError
from rcm_core.graph import NavGraph
from rcm_core.r2r_io import iter_hdf5_features, iter_tsv_features, read_connectivity, write_hdf5_features


def test_connectivity_and_graph_drop_excluded_viewpoints(hand_dir: Path) -> None:
    records = read_connectivity(hand_dir / "connectivity" / f"{HAND_SCAN}_connectivity.json")
    assert len(records) == 6 and records[5].included is False
    assert records[1].position == (2.0, 0.0, 1.5)
    g = NavGraph.load(hand_dir / "connectivity", HAND_SCAN)
    assert g.ids == [vid(n) for n in "ABCDE"]  # X (included: false) is gone, edge A-X with it
    assert g.neighbors[0] == [1]
    assert g.distance(vid("A"), vid("E")) == pytest.approx(9.0)
    assert g.distance(vid("B"), vid("D")) == pytest.approx(4.0)
    assert g.shortest_path(0, 4) == [0, 1, 2, 3, 4]
    assert g.next_hop(4, 0) == 3 and g.next_hop(2, 2) == 2


def test_dataset_episodes_and_tsv_features(hand_dir: Path) -> None:
    ds = R2RDataset(hand_dir, ("val_seen",))
    eps = ds.splits["val_seen"]
    assert [e.instr_id for e in eps] == ["7_0", "7_1", "7_2"]
    assert eps[0].start == vid("A") and eps[0].goal == vid("D")
    assert ds.feature_dim == HAND_DIM
    pano = ds.panorama(HAND_SCAN, vid("C"))
    assert pano.shape == (36, 4)
    np.testing.assert_allclose(pano.ravel(), np.array(hand_feature("C"), np.float32))
    assert pano[3, 2] == pytest.approx(200 + 30 + 0.2)


def test_hdf5_features_equal_tsv(hand_dir: Path, tmp_path: Path) -> None:
    items = list(iter_tsv_features(hand_dir / "img_features" / "hand.tsv"))
    h5 = tmp_path / "feats.h5"
    write_hdf5_features(h5, items)
    back = {(s, v): f for s, v, f in iter_hdf5_features(h5)}
    assert len(back) == len(items) == 5
    for s, v, f in items:
        np.testing.assert_array_equal(back[(s, v)], f)
    (hand_dir / "img_features" / "hand.tsv").unlink()
    ds = R2RDataset(hand_dir, ("val_seen",), feature_file=h5)
    assert ds.panorama(HAND_SCAN, vid("B"))[0, 1] == pytest.approx(100.1)


def _expect(match: str, fn, *args, **kw) -> DataError:
    with pytest.raises(DataError, match=match) as info:
        fn(*args, **kw)
    return info.value


def test_missing_file_named(tmp_path: Path) -> None:
    err = _expect("file not found", R2RDataset, tmp_path / "nowhere", ("train",))
    assert "scans.txt" in str(err)


def test_bad_json_names_file_and_position(hand_dir: Path) -> None:
    p = hand_dir / "R2R_val_seen.json"
    p.write_text('[{"path_id": 1,,}]')
    err = _expect("bad JSON", R2RDataset, hand_dir, ("val_seen",))
    assert "R2R_val_seen.json" in str(err) and "line 1" in str(err)


def test_feature_row_of_wrong_size(hand_dir: Path) -> None:
    tsv = hand_dir / "img_features" / "hand.tsv"
    lines = tsv.read_text().splitlines()
    cols = lines[2].split("\t")
    cols[5] = cols[5][:-8]  # drop bytes: no longer 36 x D float32
    lines[2] = "\t".join(cols)
    tsv.write_text("\n".join(lines) + "\n")
    err = _expect("not 36 x D float32", R2RDataset, hand_dir, ("val_seen",))
    assert "line 3" in str(err) and vid("C") in str(err) and "hand.tsv" in str(err)


def test_feature_dimension_change_between_rows(hand_dir: Path) -> None:
    import base64
    import struct
    tsv = hand_dir / "img_features" / "hand.tsv"
    lines = tsv.read_text().splitlines()
    cols = lines[1].split("\t")
    cols[5] = base64.b64encode(struct.pack("<72f", *range(72))).decode()  # D = 2
    lines[1] = "\t".join(cols)
    tsv.write_text("\n".join(lines) + "\n")
    _expect("dimension 2 differs", R2RDataset, hand_dir, ("val_seen",))


def test_tsv_row_with_missing_field(hand_dir: Path) -> None:
    tsv = hand_dir / "img_features" / "hand.tsv"
    tsv.write_text("scan\tvp\t640\t480\n")
    _expect("expected 6 tab-separated fields", R2RDataset, hand_dir, ("val_seen",))


def test_asymmetric_unobstructed(hand_dir: Path) -> None:
    p = hand_dir / "connectivity" / f"{HAND_SCAN}_connectivity.json"
    data = json.loads(p.read_text())
    data[1]["unobstructed"][0] = False  # A -> B stays, B -> A goes
    p.write_text(json.dumps(data))
    err = _expect("asymmetric 'unobstructed'", R2RDataset, hand_dir, ("val_seen",))
    assert "entries 0 and 1" in str(err) and f"{HAND_SCAN}_connectivity.json" in str(err)


def test_connectivity_field_errors(hand_dir: Path) -> None:
    p = hand_dir / "connectivity" / f"{HAND_SCAN}_connectivity.json"
    data = json.loads(p.read_text())
    data[2]["pose"] = [1, 2, 3]
    p.write_text(json.dumps(data))
    err = _expect("'pose' must be a list of 16 numbers", read_connectivity, p)
    assert "entry 2" in str(err) and vid("C") in str(err)
    data[2]["pose"] = [0] * 16
    data[3]["unobstructed"] = [True]
    p.write_text(json.dumps(data))
    _expect("'unobstructed' must be a list of 6 bools", read_connectivity, p)


def test_path_through_a_non_edge(tmp_path: Path) -> None:
    root = write_hand_dataset(tmp_path / "h", path=["A", "C", "D"])
    err = _expect("not joined by an edge", R2RDataset, root, ("val_seen",))
    assert "path_id 7" in str(err) and vid("A") in str(err) and vid("C") in str(err)


def test_path_through_an_excluded_viewpoint(tmp_path: Path) -> None:
    root = write_hand_dataset(tmp_path / "h", path=["X", "A", "B"])
    _expect("not an included viewpoint", R2RDataset, root, ("val_seen",))


def test_viewpoint_without_features(tmp_path: Path) -> None:
    root = write_hand_dataset(tmp_path / "h", skip_feature="D")
    err = _expect("no features for this included viewpoint", R2RDataset, root, ("val_seen",))
    assert f"{HAND_SCAN}_{vid('D')}" in str(err)


def test_split_field_errors(hand_dir: Path) -> None:
    p = hand_dir / "R2R_val_seen.json"
    data = json.loads(p.read_text())
    data[0]["instructions"] = "not a list"
    p.write_text(json.dumps(data))
    err = _expect("'instructions' must be a non-empty list", R2RDataset, hand_dir, ("val_seen",))
    assert "path_id 7" in str(err)
    data[0]["instructions"] = ["x"]
    data[0]["scan"] = "unknownScan"
    p.write_text(json.dumps(data))
    _expect("not in scans.txt", R2RDataset, hand_dir, ("val_seen",))


def test_distances_cached_for_100_houses() -> None:
    from rcm_world.generate import connectivity_records
    from rcm_world.layout import build_house
    houses = [build_house(f"h{i}", np.random.default_rng(i)) for i in range(100)]
    graphs = [NavGraph.from_records(h.scan, connectivity_records(h)) for h in houses]
    for g in graphs:
        d = g.distances
        assert d is g.distances  # computed once
        assert np.isfinite(d).all() and np.allclose(d, d.T)
    g = graphs[0]
    i, j = 0, len(g) - 1
    path = g.shortest_path(i, j)
    assert sum(g.edge_length(a, b) for a, b in zip(path, path[1:])) == pytest.approx(g.distances[i, j])
    assert math.isclose(g.distances[i, i], 0.0)
