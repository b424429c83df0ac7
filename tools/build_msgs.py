"""Build the `rcm_msgs` interface package (CMake + rosidl) into a venv made from the ROS PyPI wheels.

The rosidl wheels generate and compile interfaces, but their exported CMake files still name the wheel
builder's Python (`/opt/python/cp311-cp311/...` include and numpy directories). This script points
those paths at the running interpreter (idempotent; only files under the venv are touched), then
configures, builds and installs `src/rcm_msgs` with the venv as prefix, so the generated libraries
land in `<venv>/lib` (already on the wheels' library path) and the Python module in site-packages.

    python tools/build_msgs.py [--source src/rcm_msgs] [--build build/rcm_msgs]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import sysconfig
from pathlib import Path

# the wheel builder's interpreter prefix as it appears in the shipped *Export.cmake files
FOREIGN_PYTHON = re.compile(r"/opt/python/cp3\d+-cp3\d+/(include/python3\.\d+|lib/python3\.\d+/site-packages/numpy/"
                            r"(?:_core|core)/include)")


def patch_cmake_exports(prefix: Path) -> int:
    import numpy

    local = {"include": sysconfig.get_paths()["include"], "numpy": numpy.get_include()}

    def repl(m: re.Match) -> str:
        return local["include"] if m.group(1).startswith("include") else local["numpy"]

    changed = 0
    for path in (prefix / "share").rglob("*.cmake"):
        text = path.read_text(errors="surrogateescape")
        if "/opt/python/" not in text:
            continue
        new = FOREIGN_PYTHON.sub(repl, text)
        if new != text:
            path.write_text(new, errors="surrogateescape")
            changed += 1
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, default=Path("src/rcm_msgs"))
    ap.add_argument("--build", type=Path, default=Path("build/rcm_msgs"))
    args = ap.parse_args(argv)
    prefix = Path(sys.prefix)
    if prefix == Path(sys.base_prefix):
        print("build_msgs: run this with the venv's python (the wheels' CMake files live in the venv)",
              file=sys.stderr)
        return 2
    print(f"build_msgs: patched {patch_cmake_exports(prefix)} CMake files under {prefix / 'share'}")
    env = {**os.environ, "CMAKE_PREFIX_PATH": str(prefix), "AMENT_PREFIX_PATH": str(prefix)}
    args.build.mkdir(parents=True, exist_ok=True)
    steps = [
        ["cmake", "-S", str(args.source.resolve()), "-B", str(args.build.resolve()),
         f"-DCMAKE_INSTALL_PREFIX={prefix}", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF",
         "-DCMAKE_BUILD_TYPE=Release"],
        ["cmake", "--build", str(args.build.resolve()), "-j", str(os.cpu_count() or 1)],
        ["cmake", "--install", str(args.build.resolve())],
    ]
    for cmd in steps:
        done = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            print(done.stdout[-4000:] + done.stderr[-4000:], file=sys.stderr)
            print(f"build_msgs: `{' '.join(cmd[:2])}` failed (exit {done.returncode})", file=sys.stderr)
            return 1
    print(f"build_msgs: installed rcm_msgs into {prefix}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
