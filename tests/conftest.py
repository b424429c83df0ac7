"""Shared fixtures: a hand-written dataset in the official formats, and the tiny procedural world."""

from __future__ import annotations

import base64
import fcntl
import json
import os
import shutil
import struct
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (CI included), so a failure reproduces instead
# of depending on the draw; `HYPOTHESIS_PROFILE=explore pytest` searches with fresh random examples.
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
ROOT = Path(__file__).resolve().parents[1]
SOURCES = [str(p) for p in sorted((ROOT / "src").iterdir()) if (p / "setup.py").exists()]
# Subprocesses (CLIs, nodes) run the working tree's code too.
os.environ["PYTHONPATH"] = os.pathsep.join(SOURCES + [os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)

HAND_SCAN = "hAnD5cAn0x1"
# Viewpoints of the hand-written scan: name -> (x, y, included); z is 1.5 for all.
HAND_VPS = {"A": (0.0, 0.0, True), "B": (2.0, 0.0, True), "C": (4.0, 0.0, True), "D": (4.0, 2.0, True),
            "E": (4.0, 5.0, True), "X": (0.0, 2.0, False)}
HAND_EDGES = [("A", "B"), ("B", "C"), ("C", "D"), ("D", "E"), ("A", "X")]
HAND_DIM = 4


def vid(name: str) -> str:
    return (name * 32)[:32].lower().replace("x", "f") if name != "X" else "0" * 32


def hand_feature(name: str) -> list[float]:
    """[36 x 4] row-major, value = 100 * viewpoint number + 10 * view index + channel / 10."""
    k = "ABCDEX".index(name)
    return [100 * k + 10 * v + c / 10 for v in range(36) for c in range(HAND_DIM)]


def write_hand_dataset(root: Path, edges: list[tuple[str, str]] = HAND_EDGES, skip_feature: str | None = None,
                       path: list[str] | None = None) -> Path:
    names = list(HAND_VPS)
    conn = root / "connectivity"
    conn.mkdir(parents=True)
    (conn / "scans.txt").write_text(HAND_SCAN + "\n")
    entries = []
    for n in names:
        x, y, inc = HAND_VPS[n]
        unob = [(n, m) in edges or (m, n) in edges for m in names]
        entries.append({"image_id": vid(n), "pose": [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, 1.5, 0, 0, 0, 1],
                        "included": inc, "visible": unob, "unobstructed": unob, "height": 1.51})
    (conn / f"{HAND_SCAN}_connectivity.json").write_text(json.dumps(entries))
    split = [{"path_id": 7, "scan": HAND_SCAN, "path": [vid(n) for n in (path or ["A", "B", "C", "D"])],
              "heading": 0.0, "distance": 6.0,
              "instructions": ["Walk forward past the sofa and turn left.", "Go ahead then left.",
                               "Head straight, take a left and stop."]}]
    (root / "R2R_val_seen.json").write_text(json.dumps(split))
    feats = root / "img_features"
    feats.mkdir()
    lines = []
    for n in names:
        if n == skip_feature or not HAND_VPS[n][2]:
            continue
        blob = base64.b64encode(struct.pack(f"<{36 * HAND_DIM}f", *hand_feature(n))).decode()
        lines.append("\t".join([HAND_SCAN, vid(n), "640", "480", "60", blob]))
    (feats / "hand.tsv").write_text("\n".join(lines) + "\n")
    return root


@pytest.fixture
def hand_dir(tmp_path: Path) -> Path:
    return write_hand_dataset(tmp_path / "hand")


def shared_dir(factory: pytest.TempPathFactory, name: str, build: Callable[[Path], object]) -> Path:
    """A folder `build` fills once per run: under pytest-xdist the first worker to ask builds it and the
    others wait for it (a file lock), so a costly fixture is not made once per worker."""
    root = factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the workers' base folders share this parent
    out, built = root / name, root / f"{name}.built"  # the mark outside: tests digest the folder
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not built.exists():
            shutil.rmtree(out, ignore_errors=True)  # a build that died half-way
            out.mkdir()
            build(out)
            built.touch()
    return out


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from rcm_world.generate import PRESETS, generate

    return shared_dir(tmp_path_factory, "tiny_world", lambda out: generate(out, PRESETS["tiny"], seed=0,
                                                                           verbose=False))


SMALL_MODEL = ["model.hidden=64", "model.embedding_dim=32", "model.history_attention_dim=32",
               "model.text_attention_dim=32", "model.visual_attention_dim=32", "model.action_dim=32"]


def small_config(data: Path, out: Path, *extra: str):
    from rcm_trainer.config import load_config
    return load_config(None, [f"common.data={data}", f"common.out={out}", "common.batch_size=16",
                              "common.progress=false", "common.eval_every=5", *SMALL_MODEL, *extra])


@pytest.fixture(scope="session")
def tiny_models(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A navigator trained briefly by the real trainer and an untrained critic, on the tiny world."""
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import train_supervised

    def build(out: Path) -> None:
        ctx = Context.create(small_config(tiny_world, out, "supervised.iterations=15", "supervised.lr=1e-3"))
        nav = ctx.new_navigator()
        train_supervised(ctx, nav, "sl")
        ctx.save(out / "navigator.pt", "navigator", nav)
        ctx.save(out / "critic.pt", "critic", ctx.new_critic())

    out = shared_dir(tmp_path_factory, "tiny_models", build)
    return {"navigator": out / "navigator.pt", "critic": out / "critic.pt", "dir": out}


_DOMAIN = [0]
# Under pytest-xdist each worker draws from its own residue class of the ids, so concurrent tests never
# share a domain; the pid spreads concurrent runs of the suite over the ids too.
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
_WORKERS = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
if _WORKERS > 1:
    # The workers share the cores: each trains on its share of them. Two OpenMP pools of the trainer's
    # default size (2) on 2 cores spin against each other: the suite had not ended after twice its serial time.
    import torch

    _THREADS = max(1, (os.cpu_count() or 1) // _WORKERS)
    os.environ["OMP_NUM_THREADS"] = str(_THREADS)  # the subprocesses a test starts
    _set_num_threads = torch.set_num_threads
    torch.set_num_threads = lambda n: _set_num_threads(min(n, _THREADS))
    torch.set_num_threads(_THREADS)


def next_domain_id() -> int:
    """A ROS domain id (10..99) no other test of this run uses at the same time."""
    _DOMAIN[0] += 1
    return 10 + _WORKERS * ((os.getpid() * 13 + _DOMAIN[0]) % (90 // _WORKERS)) + _WORKER % _WORKERS


@pytest.fixture
def domain_id() -> int:
    """A ROS domain id of this test's own (10..99), distinct across the concurrent tests of one run."""
    return next_domain_id()
