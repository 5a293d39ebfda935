"""Read ``config/loopgnn.rviz``: its fixed frame and the topics its displays subscribe to."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

RVIZ = Path(__file__).resolve().parents[2] / "config" / "loopgnn.rviz"

#: The message type each display class of the file reads (rviz_default_plugins).
DISPLAY_TYPES = {
    "rviz_default_plugins/Path": "nav_msgs/msg/Path",
    "rviz_default_plugins/MarkerArray": "visualization_msgs/msg/MarkerArray",
    "rviz_default_plugins/TF": "tf2_msgs/msg/TFMessage",
}


@dataclass(frozen=True)
class TopicDisplay:
    """One display of the file that reads a topic."""

    name: str
    msgtype: str
    topic: str
    transient_local: bool


def load() -> dict[str, Any]:
    """Return the parsed RViz file."""
    return yaml.safe_load(RVIZ.read_text(encoding="utf-8"))


def topic_displays(config: dict[str, Any]) -> list[TopicDisplay]:
    """Return the displays that read a topic (TF reads ``/tf``)."""
    out = []
    for display in config["Visualization Manager"]["Displays"]:
        cls = display["Class"]
        if cls == "rviz_default_plugins/TF":
            out.append(TopicDisplay(display["Name"], DISPLAY_TYPES[cls], "/tf", False))
        elif "Topic" in display:
            topic = display["Topic"]
            durable = topic.get("Durability Policy", "Volatile") == "Transient Local"
            out.append(TopicDisplay(display["Name"], DISPLAY_TYPES[cls], topic["Value"], durable))
    return out
