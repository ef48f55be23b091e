"""GrandTour's topic names and its topic mapping (docs/DESIGN.md section 6), declared once.

The reader (`converters.grandtour_bags`, ``--source.type=grandtour_bags``) maps these topics; the
simulator (`lerobot_limo.sim`) records its synthetic missions under the same names. The mapping is the
generic reader's format; ``configs/grandtour_topics.yaml`` spells it out for users who want to edit it
(a test checks the two agree). Pure data: importing this module loads nothing.
"""

from __future__ import annotations

import math

IMAGE_TOPIC = "/boxi/hdr/{side}/image_raw/compressed"  # side: front, left, right
CAMERA_INFO_TOPIC = "/boxi/hdr/{side}/camera_info"
DLIO_TOPIC = "/boxi/dlio/lidar_map_odometry"
STATE_TOPIC = "/anymal/state_estimator/odometry"
ELEVATION_TOPIC = "/anymal/elevation_mapping/elevation_map_raw"
COMMAND_TOPIC = "/anymal/twist_command"  # the operator's velocity command (recorded, not converted)
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"

#: The GrandTour topic mapping (kept identical to configs/grandtour_topics.yaml; a test checks it).
GRANDTOUR_TOPICS: dict = {
    "cameras": {
        side: {"topic": IMAGE_TOPIC.format(side=side), "camera_info": CAMERA_INFO_TOPIC.format(side=side)}
        for side in ("front", "left", "right")
    },
    "poses": {
        # DLIO's pose is the Hesai LiDAR's, yawed +90 deg from the base: the correction removes that yaw.
        "dlio": {
            "type": "odometry",
            "topic": DLIO_TOPIC,
            "base_frame": "base",
            "correction": [0.0, 0.0, -math.pi / 2],
        },
        "state_estimator": {"type": "odometry", "topic": STATE_TOPIC, "base_frame": "base"},
    },
    "pose": "dlio",
    "elevation": {"topic": ELEVATION_TOPIC, "layer": "elevation", "pose": "state_estimator"},
}
