"""Loading an ONNX model into a CPU onnxruntime session and describing its tensors."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from semantic.detect.base import ModelFormatError, format_shape
from semantic.errors import InputError


def _static_dims(shape: list[object]) -> tuple[int | None, ...]:
    # onnxruntime reports a dynamic dimension as a name (str) or None
    return tuple(d if isinstance(d, int) and d > 0 else None for d in shape)


@dataclass(frozen=True)
class OnnxModel:
    """A single-input, single-image detector network; dynamic dimensions are None."""

    path: Path
    session: ort.InferenceSession
    input_name: str
    output_name: str
    input_hw: tuple[int | None, int | None]
    output_shape: tuple[int | None, ...]
    metadata: dict[str, str]

    def run(self, blob: np.ndarray) -> np.ndarray:
        """First output for a (1, 3, H, W) float32 input."""
        return self.session.run([self.output_name], {self.input_name: blob})[0]

    def probe_output_shape(self, input_hw: tuple[int, int]) -> tuple[int, ...]:
        """Concrete output shape for a zero image, for models that declare dynamic outputs."""
        return tuple(self.run(np.zeros((1, 3, *input_hw), np.float32)).shape)


def load_onnx_model(path: str | Path, intra_op_threads: int = 2) -> OnnxModel:
    """Open ``path`` on the CPU execution provider with ``intra_op_threads`` compute threads."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "model file does not exist")
    options = ort.SessionOptions()
    options.intra_op_num_threads = intra_op_threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # the detector shares a small board with the estimator: no busy-waiting between frames
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.log_severity_level = 3
    try:
        session = ort.InferenceSession(
            str(path), sess_options=options, providers=["CPUExecutionProvider"]
        )
    except Exception as exc:  # onnxruntime's load errors share no base class beyond Exception
        raise InputError(path, f"cannot load as an ONNX model: {exc}") from exc
    inputs, outputs = session.get_inputs(), session.get_outputs()
    input_shape = _static_dims(inputs[0].shape)
    if len(inputs) != 1 or len(input_shape) != 4 or input_shape[1] not in (3, None):
        shapes = ", ".join(format_shape(_static_dims(i.shape)) for i in inputs)
        raise ModelFormatError(path, f"expected one 1x3xHxW image input, found {shapes}")
    return OnnxModel(
        path=path,
        session=session,
        input_name=inputs[0].name,
        output_name=outputs[0].name,
        input_hw=(input_shape[2], input_shape[3]),
        output_shape=_static_dims(outputs[0].shape),
        metadata=dict(session.get_modelmeta().custom_metadata_map),
    )
