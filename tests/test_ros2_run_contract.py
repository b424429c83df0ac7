"""The `ros2 run PKG EXE` contract without ros2cli (docs/ros_interface.md): for the venv install and a colcon build,
ament_index finds each package and exactly one executable per name sits in <prefix>/lib/<pkg>/ and runs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXECUTABLES = {
    "rcm_core": {"rcm_eval"},
    "rcm_interfaces_py": set(),
    "rcm_msgs": set(),
    "rcm_world": {"rcm_world", "rcm_baselines"},
    "rcm_sim_node": {"rcm_sim_node"},
    "rcm_navigator_node": {"rcm_navigator_node"},
    "rcm_critic_node": {"rcm_critic_node"},
    "rcm_bringup": {"rcm_demo", "rcm_record", "rcm_replay", "rcm_say"},
    "rcm_trainer": {"rcm_train"},
}


NODES = {"rcm_sim_node": "data_dir:=/nonexistent/world", "rcm_navigator_node": "checkpoint:=/nonexistent.pt",
         "rcm_critic_node": "checkpoint:=/nonexistent.pt"}


def _check_prefix(prefix: Path) -> None:
    code = ("import sys, ament_index_python as a\n"
            "for p in sys.argv[1:]: print(p, a.get_package_prefix(p), a.get_package_share_directory(p))")
    env = {**os.environ, "ROS_DOMAIN_ID": str(10 + os.getpid() % 90),
           "AMENT_PREFIX_PATH": f"{prefix}{os.pathsep}{os.environ.get('AMENT_PREFIX_PATH', '')}"}
    out = subprocess.run([sys.executable, "-c", code, *EXECUTABLES], env=env, capture_output=True, text=True,
                         check=True).stdout.split("\n")
    found = {line.split()[0]: line.split()[1:] for line in out if line}
    runs = []  # (executable, process, whether it is a node); all started at once, most of their time is imports
    for pkg, exes in EXECUTABLES.items():
        pfx, share = found[pkg]
        assert Path(pfx).resolve() == prefix.resolve(), pkg
        assert (Path(share) / "package.xml").is_file()
        if pkg == "rcm_bringup":  # the nodes' default parameter files
            assert {f.name for f in (Path(share) / "config").iterdir()} == {"sim.yaml", "navigator.yaml",
                                                                             "critic.yaml"}
        lib = prefix / "lib" / pkg
        present = {f.name for f in lib.iterdir() if f.is_file() and os.access(f, os.X_OK)} if lib.is_dir() else set()
        assert present == exes, pkg
        for exe in sorted(exes):  # each resolves to exactly one file and runs
            # a node: a bad parameter makes it exit with a readable line, after a real start
            args = ["--ros-args", "-p", NODES[exe]] if exe in NODES else ["--help"]
            runs.append((exe, subprocess.Popen([str(lib / exe), *args], env=env, stdout=subprocess.PIPE,
                                               stderr=subprocess.PIPE, text=True), exe in NODES))
    try:
        for exe, proc, node in runs:
            stdout, stderr = proc.communicate(timeout=120)
            if node:
                assert proc.returncode == 1 and exe in stderr and "Traceback" not in stderr, stderr
            else:
                assert proc.returncode == 0 and "usage" in stdout.lower(), (exe, stderr)
    finally:
        for _, proc, _ in runs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def test_venv_install_layout() -> None:
    prefix = Path(sys.prefix)
    if not (prefix / "share" / "ament_index" / "resource_index" / "packages" / "rcm_sim_node").exists():
        pytest.fail("the workspace packages are not installed in this interpreter's prefix: run `make install`")
    _check_prefix(prefix)


def test_colcon_build_layout(tmp_path: Path) -> None:
    colcon = shutil.which("colcon") or str(Path(sys.executable).parent / "colcon")
    build, install = tmp_path / "build", tmp_path / "install"
    # the ROS underlay is the venv (as `make` sets it up): ament_cmake and rosidl come from there
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "AMENT_PREFIX_PATH": sys.prefix, "CMAKE_PREFIX_PATH": sys.prefix}
    run = subprocess.run([colcon, "--log-base", str(tmp_path / "log"), "build", "--base-paths", str(ROOT / "src"),
                          "--build-base", str(build), "--install-base", str(install), "--merge-install",
                          "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    _check_prefix(install)
