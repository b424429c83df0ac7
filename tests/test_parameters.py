"""Node parameters: a wrong type or value exits 1 with one line naming the parameter, the value and what
is allowed; an integer is accepted where a number is declared (issue 9, defect 5)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from rcm_bringup.launch import ros_env
from rcm_interfaces_py.runner import ParameterError, check_parameter


def test_check_parameter_types_and_ranges() -> None:
    assert check_parameter("t", 5, 10.0) == 5.0 and isinstance(check_parameter("t", 5, 10.0), float)
    assert check_parameter("n", 3, 10, (1, 64)) == 3
    for value, default, limits, message in (
            (10.0, 10, None, "parameter n: 10.0 is not an integer"),
            (1, False, None, "parameter n: 1 is not a boolean (true/false)"),
            (True, 1.0, None, "parameter n: True is not a number"),
            (0, 10, (1, 64), "parameter n: 0 is out of range (allowed: in [1, 64])"),
            (-1.0, 1.0, (0.0, None), "parameter n: -1.0 is out of range (allowed: >= 0.0)"),
            ("x", 1, None, "parameter n: 'x' is not an integer")):
        with pytest.raises(ParameterError) as err:
            check_parameter("n", value, default, limits)
        assert str(err.value) == message


def _start(module: str, tmp_path: Path, domain_id: int, *params: str) -> subprocess.CompletedProcess:
    args = [a for p in params for a in ("-p", p)]
    return subprocess.run([sys.executable, "-m", module, "--ros-args", *args], env=ros_env(domain_id),
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)


@pytest.mark.parametrize("param, needle", [("max_steps:=0", "max_steps: 0 is out of range"),
                                           ("max_steps:=-1", "max_steps: -1 is out of range"),
                                           ("max_steps:=10.0", "max_steps: 10.0 is not an integer"),
                                           ("wait_for_critic:=1", "wait_for_critic: 1 is not a boolean"),
                                           ("move_timeout_s:=-2", "move_timeout_s: -2.0 is out of range")])
def test_simulator_refuses_bad_parameters_in_one_line(param: str, needle: str, tmp_path: Path,
                                                      domain_id: int) -> None:
    run = _start("rcm_sim_node.sim_node", tmp_path, domain_id, param)
    assert run.returncode == 1, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert lines == [f"rcm_sim_node: parameter {needle}" + lines[0].split(needle, 1)[1]], run.stderr
    assert "Traceback" not in run.stderr


def test_integer_where_a_number_is_declared_is_accepted(tiny_world: Path, tmp_path: Path, domain_id: int) -> None:
    # the run gets past the parameters: it fails later, on the data directory it was pointed at
    run = _start("rcm_sim_node.sim_node", tmp_path, domain_id, "move_timeout_s:=5", "critic_timeout_s:=3",
                 "data_dir:=/nonexistent/world")
    assert run.returncode == 1 and "/nonexistent/world" in run.stderr and "parameter" not in run.stderr, run.stderr


def test_critic_without_cuda_and_navigator_beam_size_refused_in_one_line(tmp_path: Path, domain_id: int) -> None:
    import torch

    if not torch.cuda.is_available():
        run = _start("rcm_critic_node.critic_node", tmp_path, domain_id, "device:=cuda")
        assert run.returncode == 1 and "Traceback" not in run.stderr, run.stderr
        assert run.stderr.strip() == "rcm_critic_node: device 'cuda': no CUDA device on this machine (use cpu)"
    run = _start("rcm_navigator_node.navigator_node", tmp_path, domain_id, "beam_size:=65")
    assert run.returncode == 1 and "Traceback" not in run.stderr, run.stderr
    assert run.stderr.strip() == ("rcm_navigator_node: parameter beam_size: 65 is out of range "
                                  "(allowed: in [1, 64])")


REFUSED_BEFORE_TORCH = """
import sys
from importlib import import_module
rc = import_module(sys.argv[1]).main(["node", "--ros-args", "-p", sys.argv[2]])
print(rc, "torch" in sys.modules)
"""


@pytest.mark.parametrize("module, param", [("rcm_navigator_node.navigator_node", "beam_size:=65"),
                                           ("rcm_critic_node.critic_node", "threads:=0")])
def test_robot_side_nodes_refuse_a_bad_parameter_before_loading_torch(module: str, param: str,
                                                                      domain_id: int) -> None:
    # torch takes most of a node's start-up (about 3 s of 3.5): a mistyped parameter is told at once
    run = subprocess.run([sys.executable, "-c", REFUSED_BEFORE_TORCH, module, param], env=ros_env(domain_id),
                         capture_output=True, text=True, timeout=120)
    assert run.stdout.split() == ["1", "False"], run.stdout + run.stderr
    assert f"parameter {param.split(':=')[0]}" in run.stderr
