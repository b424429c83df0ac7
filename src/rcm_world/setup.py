"""Install script of rcm_world (ament_python; setup.cfg puts the executables in lib/<pkg> for `ros2 run`)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "rcm_world"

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
    description=("Procedural R2R-format world generator, its grounding and appearance measures, scene drawings"
                 " and the reference agents"),
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "rcm_world = rcm_world.generate:main",
        "rcm_baselines = rcm_world.baselines:main",
    ]},
)
