"""Install script of rcm_bringup (ament_python; setup.cfg puts the executables in lib/<pkg> for `ros2 run`)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "rcm_bringup"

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
    description=("Bringup of the RCM navigation stack: the demo, the launcher, recorder, replay, rcm_say and the"
                 " nodes' default parameters"),
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "rcm_demo = rcm_bringup.demo:main",
        "rcm_record = rcm_bringup.recorder:main",
        "rcm_replay = rcm_bringup.replay:main",
        "rcm_say = rcm_bringup.say:main",
    ]},
)
