"""What every ONNX detector layout shares: the input size, the output shape checked against
the layout (run once on a blank image when the model leaves it dynamic), the class names and
the score, overlap and count limits. A layout adds its preprocessing and decoding."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import ClassVar

import numpy as np

from semantic.detect.base import ModelFormatError, format_shape
from semantic.detect.names import resolve_class_names
from semantic.detect.onnx_model import OnnxModel


class OnnxDetector:
    """Base of the network detectors. Not thread-safe: the input buffer is reused from frame
    to frame."""

    layout: ClassVar[str]  # "the FastestDet layout 1x(5+C)xHxW": for errors
    box_channels: ClassVar[int]  # output channels before the C class scores
    default_input_size: ClassVar[int]  # px, for models with a dynamic input size
    names_file: ClassVar[str | None] = None  # looked for beside the model without names_path

    def __init__(
        self,
        model: OnnxModel,
        names_path: Path | None,
        conf_threshold: float,
        iou_threshold: float,
        max_detections: int,
    ) -> None:
        in_h, in_w = model.input_hw
        self.input_hw = (in_h or self.default_input_size, in_w or self.default_input_size)
        shape = model.output_shape
        if self.fits(shape) and None in shape[1:]:
            shape = model.probe_output_shape(self.input_hw)
        if not self.fits(shape):
            raise ModelFormatError(
                model.path, f"output shape {format_shape(shape)} is not {self.layout}", shape
            )
        beside = model.path.parent / self.names_file if self.names_file else None
        self.class_names = resolve_class_names(
            model, names_path, shape[1] - self.box_channels, default_names_file=beside
        )
        self.output_shape = tuple(shape)
        self.conf_threshold = conf_threshold
        self.iou_threshold = iou_threshold
        self.max_detections = max_detections
        self._model = model
        self._blob = np.empty((1, 3, *self.input_hw), dtype=np.float32)

    @staticmethod
    def fits(shape: Sequence[int | None]) -> bool:
        """Whether an output shape has this layout (dynamic dimensions allowed)."""
        raise NotImplementedError
