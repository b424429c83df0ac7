"""Shared setup() helper for the ament_python packages of this workspace.

It owns the two install layouts of the `ros2 run` contract (see ROS2_NOTES.md):
- colcon (`setup.py install/develop`): setup.cfg puts console scripts in `$base/lib/<pkg>`.
- pip (wheel / editable wheel): console scripts land in `bin/`, so a small shell wrapper per
  executable is shipped to `lib/<pkg>/` as data_files; it execs `../../bin/<exe>`.
Both layouts install the ament index marker and package.xml.
"""

from __future__ import annotations

import sys
from pathlib import Path

from setuptools import find_packages, setup

_WRAPPER = ('#!/bin/sh\n# ros2 run shim for a pip install: the console script lives in <prefix>/bin\n'
            'exec "$(dirname "$0")/../../bin/{exe}" "$@"\n')


def _is_colcon_build(argv: list[str]) -> bool:
    return any(a in ("install", "develop") for a in argv[1:])


def ament_setup(here: str, package: str, description: str, scripts: dict[str, str],
                requires: list[str] | None = None, extra_data: list | None = None) -> None:
    root = Path(here).resolve().parent
    data_files = [
        ("share/ament_index/resource_index/packages", [f"resource/{package}"]),
        (f"share/{package}", ["package.xml"]),
    ]
    configs = sorted(str(p.relative_to(root)) for p in (root / "config").glob("*.yaml"))
    if configs:
        data_files.append((f"share/{package}/config", configs))
    data_files += extra_data or []
    if scripts and not _is_colcon_build(sys.argv):
        wrap_dir = root / "build" / "ament_wrappers"
        wrap_dir.mkdir(parents=True, exist_ok=True)
        wrappers = []
        for exe in scripts:
            path = wrap_dir / exe
            path.write_text(_WRAPPER.format(exe=exe))
            path.chmod(0o755)
            wrappers.append(str(path.relative_to(root)))
        data_files.append((f"lib/{package}", wrappers))
    setup(
        name=package,
        version="0.1.0",
        packages=find_packages(exclude=["test", "tests"]),
        package_data={package: ["assets/*", "*.json", "*.yaml"]},
        data_files=data_files,
        install_requires=["setuptools"] + (requires or []),
        zip_safe=False,
        maintainer="RCM navigation stack developers",
        maintainer_email="rcm-nav@example.org",
        description=description,
        license="Apache-2.0",
        entry_points={"console_scripts": [f"{k} = {v}" for k, v in scripts.items()]},
    )
