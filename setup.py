"""ament_python package contingency_ros (also pip-installable)."""

import glob

from setuptools import find_packages, setup

PACKAGE = "contingency_ros"

data_files = [
    ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
    (f"share/{PACKAGE}", ["package.xml"]),
    (f"share/{PACKAGE}/launch", glob.glob("launch/*.launch.py")),
    (f"share/{PACKAGE}/config", glob.glob("config/*.yaml")),
    (f"share/{PACKAGE}/models", glob.glob("models/*.safetensors") + glob.glob("models/*.json")),
]
# `ros2 run contingency_ros <node>` looks in <prefix>/lib/contingency_ros; pip ignores setup.cfg's
# install_scripts, so the executables also travel as data files (their exec bit survives).
node_scripts = sorted(glob.glob("scripts/nodes/*"))
if node_scripts:
    data_files.append((f"lib/{PACKAGE}", node_scripts))
data_files = [(dest, files) for dest, files in data_files if files]

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Hierarchical contingency planning for an unprotected left turn, on ROS 2 Jazzy",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "sim_node", "policy_nodes",
                                    "planner_node", "recorder_node"]),
    package_data={PACKAGE: ["py.typed", "scenarios/*.yaml"]},
    data_files=data_files,
    python_requires=">=3.10",
    install_requires=[
        "numpy>=1.26",
        "numba>=0.60",
        "pyyaml>=6",
        "torch==2.13.0",
        "safetensors>=0.4",
        "gymnasium>=1.0",
        "tqdm>=4.66",
        "matplotlib>=3.8",
        "mcap>=1.2",
        "mcap-ros2-support>=0.5",
    ],
    extras_require={
        "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
        "test": ["pytest>=8", "pytest-timeout>=2.3", "ruff>=0.6", "mypy>=1.10", "types-PyYAML", "rosbags>=0.10"],
        "bench": ["stable-baselines3>=2.3"],
    },
    zip_safe=True,
    maintainer="contingency_ros developers",
    maintainer_email="dev@contingency-ros.invalid",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "contingency-demo = contingency_ros.cli.demo:main",
            "contingency-train = contingency_ros.cli.train:main",
            "contingency-eval = contingency_ros.cli.eval:main",
            "contingency-stack = contingency_ros.cli.stack:main",
            "contingency-bag = contingency_ros.cli.bag:main",
            "sim_node = sim_node.main:main",
            "policy_node = policy_nodes.main:main",
            "planner_node = planner_node.main:main",
            "recorder_node = recorder_node.main:main",
        ],
    },
)
