"""Install script of rcm_sim_node (ament_python; setup.cfg puts the executables in lib/<pkg> for `ros2 run`)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "rcm_sim_node"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={PACKAGE: []},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="RCM navigation stack developers",
    maintainer_email="rcm-nav@example.org",
    description="The simulator node: serves R2R-format episodes, applies moves, reports the official metrics",
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "rcm_sim_node = rcm_sim_node.sim_node:main",
    ]},
)
