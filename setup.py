"""ament_python packaging of excavator_osc (the Python packages under src/).

excavator_msgs (src/excavator_msgs) is a separate ament_cmake package and is not part of this
distribution. Works with `pip install -e .` (scripts/setup.sh) and with `colcon build`.
"""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "excavator_osc"
HERE = Path(__file__).resolve().parent


def files(pattern: str) -> list[str]:
    """Files (not directories) matching a glob, relative to this file, sorted."""
    return sorted(str(p.relative_to(HERE)) for p in HERE.glob(pattern) if p.is_file())


def share(subdir: str = "") -> str:
    return f"share/{PACKAGE}/{subdir}".rstrip("/")


CONSOLE_SCRIPTS = [
    "valve_sim = excavator_sim.nodes.valve_sim:main",
    "driver_side = excavator_sim.nodes.driver_side:main",
    "hardware_interface = excavator_control.nodes.hardware_interface:main",
    "osc_controller = excavator_control.nodes.osc_controller:main",
    "compensation_cacher = excavator_control.nodes.compensation_cacher:main",
    "recorder = excavator_control.nodes.recorder:main",
    "replay = excavator_control.nodes.replay:main",
    "excavator_launch = excavator_control.tools.launch:main",
    "excavator_analyze = excavator_control.tools.analyze:main",
    "excavator_identify = excavator_control.tools.identify:main",
    "excavator_experiments = excavator_sim.tools.experiments:main",
    "excavator_main_job = excavator_control.tools.main_job:main",
    "excavator_conformance = excavator_control.tools.conformance:main",
    "excavator_bag_repair = excavator_control.tools.bag_repair:main",
    "excavator_goal = excavator_control.tools.goal:main",
    "excavator_driver_wait = excavator_control.tools.driver_wait:main",
    "excavator_reset = excavator_control.tools.reset:main",
    "excavator_resimulate = excavator_control.tools.resimulate:main",
    "excavator_make_reference_bag = excavator_sim.tools.make_reference_bag:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Operational space control of a hydraulic excavator arm with cached "
    "open-loop compensation (ROS 2)",
    license="Apache-2.0",
    maintainer="excavator-osc maintainers",
    maintainer_email="maintainers@excavator-osc.org",
    python_requires=">=3.10",
    package_dir={"": "src"},
    packages=find_packages(
        where="src",
        include=["excavator_control", "excavator_control.*", "excavator_sim", "excavator_sim.*"],
    ),
    # PEP 561: the packages ship their inline types
    package_data={"excavator_control": ["py.typed"], "excavator_sim": ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (share(), ["package.xml"]),
        (share("config"), files("config/*.yaml") + files("config/*.xml")),
        (share("config/trajectories"), files("config/trajectories/*.yaml")),
        (share("urdf"), files("urdf/*")),
        (share("launch"), files("launch/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
