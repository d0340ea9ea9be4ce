"""ament_python package: `colcon build` installs the node executables to lib/pbvs_ros."""
from glob import glob
from pathlib import Path

from setuptools import Extension, find_packages, setup

PACKAGE = "pbvs_ros"
# Every public module in pbvs_ros/nodes/ is a node executable of the same name (docs/design.md, Executables).
NODES = sorted(p.stem for p in Path(PACKAGE, "nodes").glob("*.py") if not p.stem.startswith("_"))

# POSIT compiled (pbvs_ros/perception/posit.py says why); optional: without a C compiler the
# package installs without it and POSIT runs its Python steps.
POSIT = Extension(f"{PACKAGE}.perception._posit", [f"{PACKAGE}/perception/_posit.c"], optional=True)

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/config/studies", glob("config/studies/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/urdf", glob("urdf/*")),
    ],
    ext_modules=[POSIT],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="pbvs_ros developers",
    maintainer_email="pbvs_ros@example.org",
    description="Position-based visual servoing (Martinet et al.) as a ROS 2 node graph",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{node} = {PACKAGE}.nodes.{node}:main" for node in NODES]
        + ["pbvs = pbvs_ros.cli:main"],
    },
)
