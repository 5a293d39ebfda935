"""The shipped parameter files: generated, up to date, and consistent with the dataset configs."""

from __future__ import annotations

import numpy as np
import pytest

from loopgnn_ros.data.datasets import DATASET_NAMES, config_dir, load_dataset_config
from loopgnn_ros.nodes.detector_config import Extrinsic, detector_settings
from loopgnn_ros.nodes.param_files import PARAMETER_FILES, load_parameter_file
from loopgnn_ros.nodes.param_sets import DEMO_DETECTOR
from loopgnn_ros.nodes.pose_graph_config import pose_graph_settings


@pytest.mark.parametrize("file_name", sorted(PARAMETER_FILES))
def test_shipped_files_are_up_to_date(file_name: str) -> None:
    # regenerate with: python -m loopgnn_ros.nodes.param_files
    assert (config_dir() / file_name).read_text(encoding="utf-8") == PARAMETER_FILES[file_name]()


@pytest.mark.parametrize("name", DATASET_NAMES)
def test_dataset_files_match_the_dataset_configs(name: str) -> None:
    dataset = load_dataset_config(name)
    path = config_dir() / f"{name}.yaml"
    detector = load_parameter_file(path, "detector")
    graph = load_parameter_file(path, "pose_graph")
    assert set(detector) - {"use_sim_time"} <= set(detector_settings())
    assert set(graph) - {"use_sim_time"} <= set(pose_graph_settings())
    assert detector["use_sim_time"] is True and graph["use_sim_time"] is True
    assert (detector["image_topic"], detector["camera_info_topic"], detector["odometry_topic"]) == (
        dataset.topics.image,
        dataset.topics.camera_info,
        dataset.topics.odometry,
    )
    if dataset.intrinsics_source == "camera_info":
        assert detector["fx"] == 0.0  # intrinsics from the bag's camera_info
    else:  # bags without camera_info (nclt2ros): the node takes the config's, at the config's image size
        intr = dataset.intrinsics
        got = [detector[k] for k in ("fx", "fy", "cx", "cy", "width", "height")]
        assert got == [intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height]
    assert detector["valid_rows"] == (dataset.valid_rows if dataset.valid_rows < dataset.height else 0)
    assert detector["keyframe_distance_m"] == dataset.keyframe_distance_m
    assert detector["pairing_tolerance_s"] == pytest.approx(dataset.pairing_tolerance_ns / 1e9)
    assert detector["retrieval.retrieval_ratio"] == dataset.retrieval_ratio
    ext = {k.split(".", 1)[1]: v for k, v in detector.items() if k.startswith("body_t_camera.")}
    np.testing.assert_allclose(Extrinsic(**ext).matrix(), dataset.body_t_camera, atol=1e-9)
    np.testing.assert_allclose(np.reshape(graph["body_t_camera"], (4, 4)), dataset.body_t_camera, atol=1e-9)


def test_demo_file_holds_the_demo_settings_only() -> None:
    demo = load_parameter_file(config_dir() / "demo.yaml", "detector")
    assert demo == {name: value for name, (value, _) in DEMO_DETECTOR.items()}
    text = (config_dir() / "demo.yaml").read_text(encoding="utf-8")
    assert all(reason in text for _, reason in DEMO_DETECTOR.values())


def test_a_dataset_prepare_size_reaches_its_detector_file():
    from dataclasses import replace

    from loopgnn_ros.nodes.param_sets import dataset_detector_values

    td2 = load_dataset_config("td2")
    assert "image_height" not in dataset_detector_values(td2)  # 512 x 512: the node default, not written
    values = dataset_detector_values(replace(td2, prepare_height=0))
    assert (values["image_width"], values["image_height"]) == (512, 0)
