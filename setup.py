"""ament_python package: `colcon build` installs executables under lib/kilobot_swarm/."""
from glob import glob

from setuptools import setup

PACKAGE = "kilobot_swarm"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=["kilobot_sim", "kilobot_sim.nodes", "kilobot_sim.studies", "kilobot_controllers",
              "msg_tools"],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="kilobot_swarm maintainers",
    maintainer_email="maintainers@example.org",
    description="Minimalist exploration strategies for Kilobot swarms (LMCRW and Boolean networks).",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "kilobot-swarm = kilobot_sim.cli:main",
            "simulator = kilobot_sim.nodes.simulator:main",
            "controller = kilobot_sim.nodes.controller:main",
            "evaluator = kilobot_sim.nodes.evaluator:main",
            "ga_driver = kilobot_sim.nodes.ga_driver:main",
        ],
    },
)
