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


def _listed(names: list[str], most: int = 12) -> str:
    shown = ", ".join(names[:most])
    return shown + (f", ... ({len(names)} in all)" if len(names) > most else "")


def class_overlap_warning(
    detector_classes: list[str], class_map: dict[str, str], map_classes: list[str]
) -> str | None:
    """What to tell a user whose detector can report fewer than three of the map's classes
    (or not all of a map of fewer): every frame would find nothing to match. None when they
    share enough."""
    reported = {class_map.get(name, name) for name in detector_classes}
    mapped = sorted(set(map_classes))
    shared = sorted(reported & set(mapped))
    if len(shared) >= min(3, len(mapped)):
        return None
    return (
        f"the detector and the map share {len(shared)} of the map's {len(mapped)} classes"
        + (f" ({', '.join(shared)})" if shared else "")
        + f": the map has {_listed(mapped)}; the detector reports {_listed(sorted(reported))}"
        "; rename with frontend.detector.class_map or build the map with this detector"
    )
