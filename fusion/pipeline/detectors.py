"""Which detector a sequence gets: replayed boxes when it has them, else the configured model
(the shipped FastestDet when none is configured)."""

from __future__ import annotations

import warnings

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
        replay_detector = ReplayDetector(sequence.detections, max_detections=cfg.max_detections)
        frames, most = replay_detector.capped
        if frames:
            warnings.warn(
                f"{sequence.path}/detections.txt: {frames} frame(s) hold more than "
                f"{cfg.max_detections} boxes (at most {most}): the {cfg.max_detections} "
                "best-scored are kept (frontend.detector.max_detections)",
                stacklevel=2,
            )
        return replay_detector
    return create_detector(
        cfg.kind,
        cfg.model_path,
        cfg.names_path,
        cfg.conf_threshold,
        cfg.iou_threshold,
        cfg.max_detections,
        cfg.threads,
    )
