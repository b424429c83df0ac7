"""Codecs of the stack's messages: hypothesis round trips and rejection of malformed messages."""

from __future__ import annotations

import array
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rcm_interfaces_py.codecs import (
    MessageError,
    decode_move,
    decode_observation,
    decode_observer_report,
    decode_result,
    decode_score,
    decode_trajectory,
    encode_move,
    encode_observation,
    encode_observer_report,
    encode_result,
    encode_score,
    encode_trajectory,
)
from rcm_interfaces_py.messages import (
    REFUSALS,
    RESULT_METRICS,
    Candidate,
    CompletedTrajectory,
    CriticScore,
    EpisodeResult,
    InstructionError,
    MoveCommand,
    Observation,
    ObserverReport,
    normalize_instruction,
    unmatched,
)
from rcm_interfaces_py.topics import TOPICS, qos
from std_msgs.msg import Float32MultiArray, Int32MultiArray

ids = st.text(alphabet="0123456789abcdef_", min_size=1, max_size=32)
floats32 = st.floats(-1e6, 1e6, allow_nan=False, width=32)


@st.composite
def observations(draw) -> Observation:
    d = draw(st.integers(1, 8))
    k = draw(st.integers(0, 5))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    cands = [Candidate(draw(ids), draw(floats32), draw(floats32), rng.normal(size=d + 128).astype(np.float32))
             for _ in range(k)]
    return Observation(draw(st.integers(0, 2**31)), draw(st.integers(0, 64)), draw(ids), draw(ids), draw(ids),
                       draw(ids), draw(floats32), draw(floats32), rng.normal(size=(36, d)).astype(np.float32), cands)


@settings(max_examples=60, deadline=None)
@given(observations())
def test_observation_round_trip(obs: Observation) -> None:
    back = decode_observation(encode_observation(obs))
    assert (back.episode, back.step, back.instr_id, back.scan, back.viewpoint) == \
        (obs.episode, obs.step, obs.instr_id, obs.scan, obs.viewpoint)
    assert back.instruction_key == obs.instruction_key
    assert back.heading == pytest.approx(obs.heading) and back.elevation == pytest.approx(obs.elevation)
    np.testing.assert_array_equal(back.panorama, obs.panorama)
    assert [c.viewpoint for c in back.candidates] == [c.viewpoint for c in obs.candidates]
    for a, b in zip(back.candidates, obs.candidates):
        np.testing.assert_array_equal(a.feature, b.feature)
        assert a.heading == pytest.approx(b.heading)


@given(st.integers(0, 2**31 - 1), st.integers(0, 64),
       st.one_of(st.integers(0, 64), st.sampled_from(sorted(REFUSALS))))
def test_move_round_trip(ep: int, step: int, action: int) -> None:
    assert decode_move(encode_move(MoveCommand(ep, step, action))) == MoveCommand(ep, step, action)


@given(st.integers(0, 2**31), ids, st.lists(ids, min_size=1, max_size=12),
       st.lists(st.floats(allow_nan=True, allow_infinity=False), min_size=len(RESULT_METRICS),
                max_size=len(RESULT_METRICS)), st.text(max_size=80))
def test_result_round_trip(ep, iid, traj, values, reason) -> None:
    reason = reason.replace("\n", " ").replace("\r", " ").replace("\x00", " ")
    res = EpisodeResult(ep, iid, "stopped", reason, traj, dict(zip(RESULT_METRICS, values)))
    back = decode_result(encode_result(res))
    assert back.trajectory == traj and back.instr_id == iid and back.reason == reason.replace(",", ";")
    for k, v in res.metrics.items():
        assert (math.isnan(v) and math.isnan(back.metrics[k])) or back.metrics[k] == v


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 11), st.integers(1, 6), st.text(min_size=1, max_size=200), st.integers(0, 1000))
def test_trajectory_round_trip(t: int, d: int, instruction: str, seed: int) -> None:
    try:  # what the simulator sends: the instruction as normalised on arrival
        instruction = normalize_instruction(instruction)
    except InstructionError:
        instruction = "go"
    rng = np.random.default_rng(seed)
    traj = CompletedTrajectory(3, "7_1", instruction, [f"v{i}" for i in range(t)],
                               rng.normal(size=(t, 36, d + 128)).astype(np.float32),
                               rng.normal(size=(t, d + 128)).astype(np.float32))
    back = decode_trajectory(encode_trajectory(traj), expected_dim=d)
    assert back.instruction == instruction and back.viewpoints == traj.viewpoints
    np.testing.assert_array_equal(back.panoramas, traj.panoramas)
    np.testing.assert_array_equal(back.actions, traj.actions)


def test_trajectory_with_a_nul_in_its_instruction_is_refused() -> None:
    traj = CompletedTrajectory(3, "7_1", "go\x00 left", ["v0"], np.zeros((1, 36, 129), np.float32),
                               np.zeros((1, 129), np.float32))
    with pytest.raises(MessageError, match="forbidden character"):
        encode_trajectory(traj)


@given(st.floats(0, 1))
def test_score_round_trip(s: float) -> None:
    assert decode_score(encode_score(CriticScore(4, "1_2", s))).score == s


def _obs(d: int = 4, k: int = 2) -> Observation:
    return Observation(1, 0, "5_0", "k", "scan", "vp", 0.0, 0.0, np.zeros((36, d), np.float32),
                       [Candidate(f"c{i}", 0.0, 0.0, np.zeros(d + 128, np.float32)) for i in range(k)])


def test_malformed_observations_rejected() -> None:
    good = encode_observation(_obs())
    short = encode_observation(_obs())
    short.data = array.array("f", list(good.data)[:-5])
    with pytest.raises(MessageError, match="data values, expected"):
        decode_observation(short)
    with pytest.raises(MessageError, match="the loaded model expects 512"):
        decode_observation(good, expected_dim=512)
    missing = encode_observation(_obs())
    missing.layout.dim = [d for d in missing.layout.dim if not d.label.startswith("viewpoint:")]
    with pytest.raises(MessageError, match="missing layout label 'viewpoint:'"):
        decode_observation(missing)
    absurd = encode_observation(_obs())
    next(d for d in absurd.layout.dim if d.label == "candidates").size = 10**6
    with pytest.raises(MessageError, match="exceeds the bound"):
        decode_observation(absurd)
    nan = encode_observation(_obs())
    nan.data[5] = float("nan")
    with pytest.raises(MessageError, match="NaN"):
        decode_observation(nan)
    with pytest.raises(MessageError, match="missing layout dim 'episode'"):
        decode_observation(Float32MultiArray())


def test_malformed_moves_and_scores_rejected() -> None:
    with pytest.raises(MessageError, match="expected \\[episode, step, action\\]"):
        decode_move(Int32MultiArray(data=[1, 2]))
    with pytest.raises(MessageError, match="action 999"):
        decode_move(Int32MultiArray(data=[1, 2, 999]))
    with pytest.raises(MessageError, match="action -3"):
        decode_move(Int32MultiArray(data=[1, 2, -3]))
    bad = encode_score(CriticScore(1, "x", 0.5))
    bad.data = array.array("d", [3.0])
    with pytest.raises(MessageError, match="in \\[0, 1\\]"):
        decode_score(bad)


def test_observer_report_round_trip_refusals_and_what_is_unmatched() -> None:
    report = ObserverReport("/rcm_recorder@4711", {"observation": 1, "cmd_move": 0, "/diagnostics": 3})
    back = decode_observer_report(encode_observer_report(report))
    assert back == report
    # what the simulator waits for: fewer matched publishers than it sees; unrecorded topics are skipped
    assert unmatched(back, {"observation": 1, "cmd_move": 1, "trajectory": 1}) == ["cmd_move (0 of 1)"]
    assert unmatched(back, {"observation": 1, "cmd_move": 0}) == []
    unknown = encode_observer_report(report)
    unknown.layout.dim[1].label = "secrets"
    with pytest.raises(MessageError, match="unknown topic or label 'secrets'"):
        decode_observer_report(unknown)
    huge = encode_observer_report(report)
    huge.layout.dim[1].size = 10**6
    with pytest.raises(MessageError, match="exceeds the bound"):
        decode_observer_report(huge)
    mismatch = encode_observer_report(report)
    mismatch.data = array.array("i", [1, 1, 3])
    with pytest.raises(MessageError, match="does not repeat"):
        decode_observer_report(mismatch)
    with pytest.raises(MessageError, match="missing layout label 'observer:'"):
        decode_observer_report(Int32MultiArray())


def test_encoder_refuses_bad_fields() -> None:
    obs = _obs()
    obs.viewpoint = "a,b"
    with pytest.raises(MessageError, match="forbidden character"):
        encode_observation(obs)
    obs = _obs()
    obs.candidates[0].feature = np.zeros(3, np.float32)
    with pytest.raises(MessageError, match="candidate 0 feature shape"):
        encode_observation(obs)


def test_topics_are_relative_with_profiles() -> None:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    from rcm_interfaces_py.topics import DIAGNOSTICS, message_class, msg_class
    for name, spec in TOPICS.items():
        assert not spec.name.startswith("/") or name == DIAGNOSTICS  # /diagnostics: absolute by convention
        assert msg_class(name).__name__ == spec.type_name.split("/")[-1]
        profile = qos(name)
        assert profile.reliability == ReliabilityPolicy.RELIABLE
        assert (profile.durability == DurabilityPolicy.TRANSIENT_LOCAL) == spec.latched
    # a type name read from a bag imports nothing outside the message packages
    assert message_class("os/msg/system") is None and message_class("std_msgs/msg/String").__name__ == "String"
    assert message_class("std_msgs/srv/String") is None and message_class("geometry_msgs/msg/__init__") is None


def test_parameter_files_match_the_declared_defaults() -> None:
    from pathlib import Path

    import yaml
    from rcm_critic_node.critic_node import PARAMETERS as CRITIC
    from rcm_navigator_node.navigator_node import PARAMETERS as NAVIGATOR
    from rcm_sim_node.sim_node import PARAMETERS as SIM
    config = Path(__file__).resolve().parents[1] / "src" / "rcm_bringup" / "config"
    for path, node, params in ((config / "sim.yaml", "rcm_sim", SIM),
                               (config / "navigator.yaml", "rcm_navigator", NAVIGATOR),
                               (config / "critic.yaml", "rcm_critic", CRITIC)):
        values = yaml.safe_load(path.read_text())[node]["ros__parameters"]
        assert values == {k: v for k, (v, _) in params.items()}, path
        assert all(text for _, text in params.values())  # every parameter has a description


def test_results_log_appends_one_line_per_episode_and_reads_back(tmp_path) -> None:
    from rcm_interfaces_py.results_log import ResultsLog, read_results_log

    path = tmp_path / "r.jsonl"
    log = ResultsLog(path)
    for k in range(3):
        log.append({"instr_id": f"{k}_0", "trajectory": [["a", 0.0, 0.0]], "episode": k + 1, "status": "stopped",
                    "success": float(k == 1), "decision_latency_s": [0.01 * k, 0.02], "published": {"episode": k + 1}})
        assert len(path.read_text().splitlines()) == k + 1  # appended, never rewritten
    run = read_results_log(path)
    assert [r["instr_id"] for r in run["results"]] == ["0_0", "1_0", "2_0"]
    assert run["decision_latency_s"] == [0.0, 0.02, 0.01, 0.02, 0.02, 0.02]
    assert run["published"] == {"episode": 3} and run["episodes"][1]["success"] == 1.0
    assert "trajectory" not in run["episodes"][0] and "decision_latency_s" not in run["episodes"][0]
    path.write_text(path.read_text() + "{not json\n")
    with pytest.raises(ValueError, match=r"r.jsonl: line 4 is not JSON"):
        read_results_log(path)
    ResultsLog(path)  # a new run starts the file afresh
    assert read_results_log(path)["results"] == []
