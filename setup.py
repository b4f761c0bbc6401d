"""ament_python package contingency_ros (also pip-installable)."""

import glob

from setuptools import find_packages, setup

PACKAGE = "contingency_ros"

data_files = [
    ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
    (f"share/{PACKAGE}", ["package.xml", "LICENSE", "NOTICE"]),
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
    version="0.5.0",
    description="Hierarchical contingency planning for an unprotected left turn, on ROS 2 Jazzy",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "sim_node", "policy_nodes",
                                    "planner_node", "recorder_node", "viewer_node"]),
    # The packages sit at the top of the checkout. Naming it as the package root lets
    # `pip install -e .` put the checkout on sys.path (setuptools' lenient editable mode)
    # rather than install an import finder, which setuptools announces with a notice box.
    package_dir={"": "."},
    package_data={PACKAGE: ["py.typed", "scenarios/*.yaml", "ros/fastdds_discovery.xml"]},
    data_files=data_files,
    python_requires=">=3.11",
    # What the library, the nodes and contingency-bag need (package.xml lists the same by
    # rosdep key). Policies act in numpy from safetensors weights: torch is for training only.
    install_requires=[
        "numpy>=1.26",
        "numba>=0.60",
        "pyyaml>=6",
        "safetensors>=0.4",
        "tqdm>=4.66",
        "mcap>=1.2",
        "mcap-ros2-support>=0.5",
        "zstandard>=0.22",
        "lz4>=4",
    ],
    extras_require={
        "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
        # contingency-train (and its curves), the Gymnasium env, checks against torch.
        # torch is pinned to the CPU build on local disk; an unpinned torch pulls a CUDA build.
        "train": ["torch==2.13.0", "gymnasium>=1.0", "matplotlib>=3.8"],
        # contingency-bag plot, scripts/draw_scenario.py, scripts/render_results.py.
        "plot": ["matplotlib>=3.8"],
        "test": ["pytest>=8", "pytest-timeout>=2.3", "ruff>=0.6", "mypy>=1.10", "types-PyYAML",
                 "rosbags>=0.10"],
        "bench": ["stable-baselines3>=2.3"],
        # viewer_node (contingency-stack --view): the Foxglove WebSocket server. websockets is
        # the independent protocol client of test/test_viewer.py and bench/viewer.py.
        "view": ["foxglove-sdk>=0.30", "websockets>=12"],
        "sumo": ["eclipse-sumo==1.28.0", "libsumo==1.28.0", "sumolib==1.28.0", "traci==1.28.0"],
        # contingency-eval --controllers pomcp (contingency_ros/baselines/pomcp.py).
        "baselines": ["pomdp-py==1.3.5.1"],
    },
    zip_safe=True,
    maintainer="contingency_ros developers",
    maintainer_email="dev@contingency-ros.invalid",
    license="Apache-2.0",
    license_files=["LICENSE", "NOTICE"],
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
            "viewer_node = viewer_node.main:main",
        ],
    },
)
