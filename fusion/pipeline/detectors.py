"""Which detector a sequence gets: replayed boxes when it has them, else the configured model
(the shipped FastestDet when none is configured)."""

from __future__ import annotations

from semantic.detect import Detector, ReplayDetector, create_detector
from semantic.errors import ConfigError
from semantic.frontend.config import DetectorConfig
from semantic.io import SequenceReader


def detector_for(sequence: SequenceReader, cfg: DetectorConfig) -> Detector:
    replay = cfg.source == "replay" or (cfg.source == "auto" and sequence.detections is not None)
    if replay:
        if sequence.detections is None:
            raise ConfigError(
                "frontend.detector", "source", f"replay needs {sequence.path}/detections.txt"
            )
        return ReplayDetector(sequence.detections)
    return create_detector(
        cfg.kind,
        cfg.model_path,
        cfg.names_path,
        cfg.conf_threshold,
        cfg.iou_threshold,
        cfg.max_detections,
        cfg.threads,
    )
