"""ament_python / pip build script of loopgnn_ros."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "loopgnn_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["loopgnn_ros", "loopgnn_ros.*", "msg_adapters", "msg_adapters.*"]),
    package_data={"loopgnn_ros": ["weights/*", "py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.rviz")),
        (f"share/{PACKAGE}/config/datasets", glob("config/datasets/*.yaml")),
        (f"share/{PACKAGE}/config/frontends", glob("config/frontends/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="loopgnn_ros developers",
    maintainer_email="loopgnn-ros@example.org",
    description="Visual loop closure detection through deep graph consensus (LoopGNN) for ROS 2 Jazzy.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "detector = loopgnn_ros.nodes.detector_node:main",
            "pose_graph = loopgnn_ros.nodes.pose_graph_node:main",
            "replay = loopgnn_ros.nodes.replay_node:main",
            "loopgnn = loopgnn_ros.cli:main",
        ],
    },
)
