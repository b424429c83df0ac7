"""Codecs between the plain message types and standard `std_msgs` multi-array messages.

Numbers travel in the typed `data` arrays (filled with `array.array(...).frombytes`, the fast way);
the `layout.dim` entries carry the shape (size/stride) and, in their labels, the identifiers
(`instr_id:...`, `viewpoint:...`). So `ros2 topic echo` or any subscriber can read every topic with
standard types, and nothing is pickled or sent as JSON numbers. Decoders bound every size and raise
`MessageError` with the reason.

Observation (Float32MultiArray)
    dims: episode(size=id) step(size=n) views(36, stride=D) candidates(K, stride=D+128)
          instr_id:<id> instruction_key:<key> scan:<scan> viewpoint:<vp> cand_viewpoints:<vp,vp,...>
    data: heading, elevation, K candidate headings, K candidate elevations, panorama (36*D),
          candidate features (K*(D+128)); data_offset = 2 + 2K
EpisodeStart (Int32MultiArray): dims episode, max_steps, free (size = 0/1), instr_id:, scan:, viewpoint:,
    instruction:; data = [episode, max_steps, free]
MoveCommand (Int32MultiArray): data = [episode, step, action] (REFUSE = -1 / REFUSE_UNKNOWN_WORDS = -2:
  decline the episode)
EpisodeResult (Float64MultiArray): dims episode, instr_id:, status:, reason:, trajectory:<vp,...>,
    metrics:<names> (size = n); data = metric values
CompletedTrajectory (Float32MultiArray): dims episode, steps(T), feature(D+128), instr_id:,
    instruction:, viewpoints:; data = panoramas (T*36*F), actions (T*F)
CriticScore (Float64MultiArray): dims episode, instr_id:; data = [score] (NaN: the critic declined, e.g.
    an instruction it cannot read)
ObserverReport (Int32MultiArray): dims observer:<id>, then one per recorded topic (label = topic name,
    size = publishers matched); data = the same counts
"""

from __future__ import annotations

import array
import math

import numpy as np
from rcm_core.conventions import MAX_FEATURE_DIM, NUM_VIEWS, ORIENT_DIM
from std_msgs.msg import Float32MultiArray, Float64MultiArray, Int32MultiArray, MultiArrayDimension

from .messages import (
    MAX_CANDIDATES,
    MAX_ID_CHARS,
    MAX_INSTRUCTION_CHARS,
    MAX_STEPS,
    REFUSALS,
    RESULT_METRICS,
    Candidate,
    CompletedTrajectory,
    CriticScore,
    EpisodeResult,
    EpisodeStart,
    MoveCommand,
    Observation,
    ObserverReport,
)
from .topics import TOPICS

MAX_MATCHED = 10_000  # publishers one observer can report on a topic

UINT32_MAX = 2**32 - 1


class MessageError(ValueError):
    """A message that does not decode; the text says what is wrong."""


def _dim(label: str, size: int = 0, stride: int = 0) -> MultiArrayDimension:
    return MultiArrayDimension(label=label, size=int(size), stride=int(stride))


def _floats(values: np.ndarray, code: str) -> array.array:
    arr = array.array(code)
    arr.frombytes(np.ascontiguousarray(values, dtype=np.float32 if code == "f" else np.float64).tobytes())
    return arr


def _text(value: str, name: str, limit: int = MAX_ID_CHARS) -> str:
    if not isinstance(value, str):
        raise MessageError(f"{name} must be a string")
    if len(value) > limit:
        raise MessageError(f"{name} is {len(value)} characters, more than {limit}")
    if any(c in value for c in ("\n", "\r", "\x00")) or (name != "instruction" and "," in value):
        raise MessageError(f"{name} {value[:40]!r} contains a forbidden character")
    return value


class _Dims:
    """Named access to layout dims: numeric ones by label, text ones by `label:` prefix."""

    def __init__(self, msg, kind: str) -> None:
        self.kind = kind
        self.numbers: dict[str, tuple[int, int]] = {}
        self.texts: dict[str, str] = {}
        if len(msg.layout.dim) > 32:
            raise MessageError(f"{kind}: {len(msg.layout.dim)} layout dims, more than 32")
        for d in msg.layout.dim:
            name, sep, rest = d.label.partition(":")
            if sep:
                self.texts[name] = rest
            else:
                self.numbers[name] = (d.size, d.stride)

    def number(self, name: str, limit: int = UINT32_MAX) -> tuple[int, int]:
        if name not in self.numbers:
            raise MessageError(f"{self.kind}: missing layout dim {name!r}")
        size, stride = self.numbers[name]
        if size > limit:
            raise MessageError(f"{self.kind}: {name} = {size} exceeds the bound {limit}")
        return size, stride

    def text(self, name: str, limit: int = MAX_ID_CHARS) -> str:
        if name not in self.texts:
            raise MessageError(f"{self.kind}: missing layout label {name + ':'!r}")
        value = self.texts[name]
        if len(value) > limit:
            raise MessageError(f"{self.kind}: {name} is {len(value)} characters, more than {limit}")
        return value

    def id_list(self, name: str, count: int | None = None) -> list[str]:
        raw = self.text(name, limit=(MAX_ID_CHARS + 1) * max(MAX_CANDIDATES, MAX_STEPS + 1))
        items = raw.split(",") if raw else []
        if count is not None and len(items) != count:
            raise MessageError(f"{self.kind}: {name} lists {len(items)} ids, expected {count}")
        if any(not i or len(i) > MAX_ID_CHARS for i in items):
            raise MessageError(f"{self.kind}: {name} holds an empty or overlong id")
        return items


def _finite(values: np.ndarray, kind: str, what: str) -> None:
    if not np.isfinite(values).all():
        raise MessageError(f"{kind}: {what} contains NaN or infinity")


# ------------------------------------------------------------------ observation
def encode_observation(obs: Observation) -> Float32MultiArray:
    pano = np.asarray(obs.panorama, np.float32)
    if pano.ndim != 2 or pano.shape[0] != NUM_VIEWS:
        raise MessageError(f"observation: panorama shape {pano.shape} is not [36, D]")
    d = pano.shape[1]
    k = len(obs.candidates)
    if k > MAX_CANDIDATES:
        raise MessageError(f"observation: {k} candidates, more than {MAX_CANDIDATES}")
    feats = np.zeros((k, d + ORIENT_DIM), np.float32)
    for i, c in enumerate(obs.candidates):
        if np.shape(c.feature) != (d + ORIENT_DIM,):
            raise MessageError(f"observation: candidate {i} feature shape {np.shape(c.feature)} "
                               f"is not [{d + ORIENT_DIM}]")
        feats[i] = c.feature
    head = np.array([obs.heading, obs.elevation] + [c.heading for c in obs.candidates] +
                    [c.elevation for c in obs.candidates], np.float32)
    msg = Float32MultiArray()
    msg.layout.dim = [
        _dim("episode", obs.episode), _dim("step", obs.step), _dim("views", NUM_VIEWS, d),
        _dim("candidates", k, d + ORIENT_DIM), _dim("instr_id:" + _text(obs.instr_id, "instr_id")),
        _dim("instruction_key:" + _text(obs.instruction_key, "instruction_key")),
        _dim("scan:" + _text(obs.scan, "scan")), _dim("viewpoint:" + _text(obs.viewpoint, "viewpoint")),
        _dim("cand_viewpoints:" + ",".join(_text(c.viewpoint, "candidate viewpoint") for c in obs.candidates)),
    ]
    msg.layout.data_offset = 2 + 2 * k
    msg.data = _floats(np.concatenate([head, pano.ravel(), feats.ravel()]), "f")
    return msg


def decode_observation(msg: Float32MultiArray, expected_dim: int | None = None) -> Observation:
    dims = _Dims(msg, "observation")
    episode, _ = dims.number("episode")
    step, _ = dims.number("step", MAX_STEPS)
    views, d = dims.number("views", NUM_VIEWS)
    k, f = dims.number("candidates", MAX_CANDIDATES)
    if views != NUM_VIEWS:
        raise MessageError(f"observation: {views} views, expected 36")
    if not 1 <= d <= MAX_FEATURE_DIM or f != d + ORIENT_DIM:
        raise MessageError(f"observation: feature dimension {d} (candidate stride {f}) is invalid")
    if expected_dim is not None and d != expected_dim:
        raise MessageError(f"observation: feature dimension {d}, the loaded model expects {expected_dim}")
    data = np.frombuffer(msg.data, np.float32) if isinstance(msg.data, array.array) else np.asarray(msg.data,
                                                                                                   np.float32)
    want = 2 + 2 * k + NUM_VIEWS * d + k * f
    if data.size != want:
        raise MessageError(f"observation: {data.size} data values, expected {want} for D = {d}, K = {k}")
    _finite(data, "observation", "data")
    cand_ids = dims.id_list("cand_viewpoints", k)
    pano = data[2 + 2 * k: 2 + 2 * k + NUM_VIEWS * d].reshape(NUM_VIEWS, d).copy()
    feats = data[2 + 2 * k + NUM_VIEWS * d:].reshape(k, f)
    cands = [Candidate(cand_ids[i], float(data[2 + i]), float(data[2 + k + i]), feats[i].copy()) for i in range(k)]
    return Observation(episode, step, dims.text("instr_id"), dims.text("instruction_key"), dims.text("scan"),
                       dims.text("viewpoint"), float(data[0]), float(data[1]), pano, cands)


# ------------------------------------------------------------------ episode
def encode_episode(ep: EpisodeStart) -> Int32MultiArray:
    msg = Int32MultiArray()
    msg.layout.dim = [_dim("episode", ep.episode), _dim("max_steps", ep.max_steps), _dim("free", int(ep.free)),
                      _dim("instr_id:" + _text(ep.instr_id, "instr_id")), _dim("scan:" + _text(ep.scan, "scan")),
                      _dim("viewpoint:" + _text(ep.viewpoint, "viewpoint")),
                      _dim("instruction:" + _text(ep.instruction, "instruction", MAX_INSTRUCTION_CHARS))]
    msg.data = array.array("i", [int(ep.episode), int(ep.max_steps), int(ep.free)])
    return msg


def decode_episode(msg: Int32MultiArray) -> EpisodeStart:
    dims = _Dims(msg, "episode")
    episode, _ = dims.number("episode")
    max_steps, _ = dims.number("max_steps", MAX_STEPS)
    free, _ = dims.number("free", 1)
    instruction = dims.text("instruction", MAX_INSTRUCTION_CHARS)
    if not instruction.strip():
        raise MessageError("episode: the instruction is empty")
    return EpisodeStart(episode, dims.text("instr_id"), dims.text("scan"), dims.text("viewpoint"), instruction,
                        max_steps, bool(free))


# ------------------------------------------------------------------- move
def encode_move(cmd: MoveCommand) -> Int32MultiArray:
    msg = Int32MultiArray()
    msg.layout.dim = [_dim("episode"), _dim("step"), _dim("action")]
    msg.data = array.array("i", [int(cmd.episode), int(cmd.step), int(cmd.action)])
    return msg


def decode_move(msg: Int32MultiArray) -> MoveCommand:
    data = list(msg.data)
    if len(data) != 3:
        raise MessageError(f"move: {len(data)} values, expected [episode, step, action]")
    episode, step, action = data
    if episode < 0 or step < 0:
        raise MessageError(f"move: negative episode {episode} or step {step}")
    if not (0 <= action <= MAX_CANDIDATES or action in REFUSALS):
        raise MessageError(f"move: action {action} outside 0..{MAX_CANDIDATES} (or {sorted(REFUSALS)}: refuse the "
                           "episode)")
    return MoveCommand(episode, step, action)


# ------------------------------------------------------------------ result
def encode_result(res: EpisodeResult) -> Float64MultiArray:
    msg = Float64MultiArray()
    names = list(RESULT_METRICS)
    msg.layout.dim = [_dim("episode", res.episode), _dim("instr_id:" + _text(res.instr_id, "instr_id")),
                      _dim("status:" + _text(res.status, "status")),
                      _dim("reason:" + _text(res.reason.replace(",", ";"), "reason", 512)),
                      _dim("trajectory:" + ",".join(_text(v, "viewpoint") for v in res.trajectory)),
                      _dim("metrics:" + ",".join(names), len(names))]
    msg.data = _floats(np.array([res.metrics.get(n, math.nan) for n in names], np.float64), "d")
    return msg


def decode_result(msg: Float64MultiArray) -> EpisodeResult:
    dims = _Dims(msg, "result")
    episode, _ = dims.number("episode")
    names = dims.text("metrics", 1024).split(",")
    data = list(msg.data)
    if len(data) != len(names):
        raise MessageError(f"result: {len(data)} values for {len(names)} metric names")
    return EpisodeResult(episode, dims.text("instr_id"), dims.text("status"), dims.text("reason", 512),
                         dims.id_list("trajectory"), dict(zip(names, (float(x) for x in data))))


# -------------------------------------------------------------- trajectory
def encode_trajectory(traj: CompletedTrajectory) -> Float32MultiArray:
    panos = np.asarray(traj.panoramas, np.float32)
    acts = np.asarray(traj.actions, np.float32)
    if panos.ndim != 3 or panos.shape[1] != NUM_VIEWS or acts.shape != (panos.shape[0], panos.shape[2]):
        raise MessageError(f"trajectory: shapes {panos.shape} / {acts.shape} are not [T, 36, F] / [T, F]")
    t, f = panos.shape[0], panos.shape[2]
    msg = Float32MultiArray()
    msg.layout.dim = [_dim("episode", traj.episode), _dim("steps", t, NUM_VIEWS * f), _dim("feature", f),
                      _dim("instr_id:" + _text(traj.instr_id, "instr_id")),
                      _dim("instruction:" + _text(traj.instruction, "instruction", MAX_INSTRUCTION_CHARS)),
                      _dim("viewpoints:" + ",".join(_text(v, "viewpoint") for v in traj.viewpoints))]
    msg.data = _floats(np.concatenate([panos.ravel(), acts.ravel()]), "f")
    return msg


def decode_trajectory(msg: Float32MultiArray, expected_dim: int | None = None) -> CompletedTrajectory:
    dims = _Dims(msg, "trajectory")
    episode, _ = dims.number("episode")
    t, _ = dims.number("steps", MAX_STEPS + 1)
    f, _ = dims.number("feature", MAX_FEATURE_DIM + ORIENT_DIM)
    if t < 1 or f <= ORIENT_DIM:
        raise MessageError(f"trajectory: {t} steps of feature size {f} is invalid")
    if expected_dim is not None and f != expected_dim + ORIENT_DIM:
        raise MessageError(f"trajectory: feature size {f}, the critic expects {expected_dim + ORIENT_DIM}")
    data = np.frombuffer(msg.data, np.float32) if isinstance(msg.data, array.array) else np.asarray(msg.data,
                                                                                                   np.float32)
    want = t * NUM_VIEWS * f + t * f
    if data.size != want:
        raise MessageError(f"trajectory: {data.size} data values, expected {want}")
    _finite(data, "trajectory", "data")
    panos = data[: t * NUM_VIEWS * f].reshape(t, NUM_VIEWS, f).copy()
    acts = data[t * NUM_VIEWS * f:].reshape(t, f).copy()
    return CompletedTrajectory(episode, dims.text("instr_id"), dims.text("instruction", MAX_INSTRUCTION_CHARS),
                               dims.id_list("viewpoints"), panos, acts)


# ------------------------------------------------------------------- score
def encode_score(score: CriticScore) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.layout.dim = [_dim("episode", score.episode), _dim("instr_id:" + _text(score.instr_id, "instr_id"))]
    msg.data = array.array("d", [float(score.score)])
    return msg


def decode_score(msg: Float64MultiArray) -> CriticScore:
    dims = _Dims(msg, "score")
    episode, _ = dims.number("episode")
    data = list(msg.data)
    if len(data) != 1 or not (0.0 <= data[0] <= 1.0 or math.isnan(data[0])):
        raise MessageError(f"score: expected one value in [0, 1] (NaN: declined), got {data[:3]}")
    return CriticScore(episode, dims.text("instr_id"), float(data[0]))


# ------------------------------------------------------------------ observer report
def encode_observer_report(report: ObserverReport) -> Int32MultiArray:
    msg = Int32MultiArray()
    names = list(report.matched)
    msg.layout.dim = [_dim("observer:" + _text(report.observer, "observer"))] + \
        [_dim(n, report.matched[n]) for n in names]
    msg.data = array.array("i", [int(report.matched[n]) for n in names])
    return msg


def decode_observer_report(msg: Int32MultiArray) -> ObserverReport:
    dims = _Dims(msg, "observer report")
    observer = dims.text("observer")
    unknown = sorted(set(dims.texts) - {"observer"}) + sorted(set(dims.numbers) - set(TOPICS))
    if unknown:
        raise MessageError(f"observer report: unknown topic or label {unknown[0]!r}")
    matched = {name: dims.number(name, MAX_MATCHED)[0] for name in dims.numbers}
    if list(msg.data) != list(matched.values()):
        raise MessageError("observer report: data does not repeat the matched counts of the dims")
    return ObserverReport(observer, matched)
