"""Give a pip-installed workspace the `ros2 run PKG EXE` layout (docs/ros_interface.md).

colcon runs `setup.py install`, which honours each package's setup.cfg and puts its console scripts
in `<prefix>/lib/<pkg>/`. pip ignores `install_scripts` and puts them in `<prefix>/bin/`. After a pip
install, this script writes for every executable of the named packages a two-line shell wrapper at
`<prefix>/lib/<pkg>/<exe>` that execs `<prefix>/bin/<exe>`, reading the executables from the
installed distributions' entry points (so the packages' setup.py stay the standard ament_python form).

    python tools/ros2_run_shims.py rcm_core rcm_sim_node ...
"""

from __future__ import annotations

import sys
from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

WRAPPER = ('#!/bin/sh\n# ros2 run shim for a pip install: the console script lives in <prefix>/bin\n'
           'exec "$(dirname "$0")/../../bin/{exe}" "$@"\n')


def write_shims(packages: list[str], prefix: Path) -> list[Path]:
    written = []
    for pkg in packages:
        try:
            eps = distribution(pkg).entry_points
        except PackageNotFoundError:
            raise SystemExit(f"ros2_run_shims: {pkg} is not installed in {prefix}") from None
        for ep in eps.select(group="console_scripts"):
            path = prefix / "lib" / pkg / ep.name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(WRAPPER.format(exe=ep.name))
            path.chmod(0o755)
            written.append(path)
    return written


if __name__ == "__main__":
    shims = write_shims(sys.argv[1:], Path(sys.prefix))
    print(f"ros2_run_shims: {len(shims)} executables under {Path(sys.prefix) / 'lib'}")
