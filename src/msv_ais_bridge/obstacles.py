"""The obstacle type and its prediction, for the bridge's users: re-exported from :mod:`msv_model.obstacles`.

``Obstacle`` is a vessel-world type (the NMPC predicts with it), so it lives in the vessel-model package. Its
message, ``ais/obstacles``, is written and read at the one message boundary, :mod:`msv_ros.convert`
(``obstacles_msg`` / ``from_obstacles``; the layout in docs/AIS.md).
"""

from __future__ import annotations

from msv_model.obstacles import Obstacle, PredictionDirection, polygon_world, predict, predict_polygons, rotation

__all__ = ["Obstacle", "PredictionDirection", "polygon_world", "predict", "predict_polygons", "rotation"]
