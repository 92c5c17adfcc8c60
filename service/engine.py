"""The onnxruntime session behind the service: loads an exported engine, reads its metadata, warms it up.

The metadata is read and validated by `model.onnx_contract.parse_metadata`, the contract's one reader.

A missing, corrupt or foreign file becomes one `CheckpointError` naming the file, so start-up fails with a
single clear line instead of an onnxruntime traceback.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.errors import CheckpointError
from model.onnx_contract import ATTENTION_FUSED, INPUT_NAMES, OUTPUT_NAMES, EngineMetadata, parse_metadata

TENSORRT_PROVIDER = "TensorrtExecutionProvider"


@dataclass(frozen=True)
class EngineOutputs:
    """One engine call's outputs, batch first: scores (N, k), labels (N, k), boxes (N, k, 4) xyxy in
    network-input pixels, rotations (N, k, 3, 3), translations (N, k, 3) metres."""

    scores: np.ndarray
    labels: np.ndarray
    boxes: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray

    def item(self, index: int) -> EngineOutputs:
        return EngineOutputs(*(array[index : index + 1] for array in self.as_tuple()))

    def as_tuple(self) -> tuple[np.ndarray, ...]:
        return (self.scores, self.labels, self.boxes, self.rotations, self.translations)


class Engine:
    """An onnxruntime session and the engine's metadata; `run` is thread-safe and releases the GIL."""

    def __init__(
        self,
        path: Path | str,
        providers: list[str],
        intra_op_threads: int = 0,
        spin: bool = True,
        spin_between_calls: bool = True,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise CheckpointError(self.path, "model file not found")
        started = time.perf_counter()
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(intra_op_threads)
        options.log_severity_level = 3
        # Spinning keeps idle intra-op threads busy-waiting for the next operator: the fastest choice when the
        # engine owns the cores, but on a small CPU it takes them from the HTTP work between engine calls.
        options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
        # After a call returns, spinning threads would keep burning the cores while the server decodes the
        # next frame and writes the answer; stopping them there keeps the fast hand-offs inside a call.
        options.add_session_config_entry("session.force_spinning_stop", "0" if spin_between_calls else "1")
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=options, providers=providers)
        except Exception as err:  # onnxruntime raises several private exception types for a bad file
            first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise CheckpointError(self.path, f"cannot load ONNX model: {first_line[:300]}") from None
        props = self.session.get_modelmeta().custom_metadata_map
        self.metadata: EngineMetadata = parse_metadata(props, self.path)
        self._check_io()
        self.providers: list[str] = self.session.get_providers()
        self.load_seconds = time.perf_counter() - started
        self.onnxruntime_version: str = ort.__version__

    def _check_io(self) -> None:
        inputs = {item.name for item in self.session.get_inputs()}
        outputs = {item.name for item in self.session.get_outputs()}
        if inputs != set(INPUT_NAMES):
            raise CheckpointError(self.path, f"engine inputs {sorted(inputs)}, expected {list(INPUT_NAMES)}")
        missing = set(OUTPUT_NAMES) - outputs
        if missing:
            raise CheckpointError(self.path, f"engine outputs lack {sorted(missing)}")

    def run(self, images: np.ndarray, intrinsics: np.ndarray) -> EngineOutputs:
        """images (N, 3, H, W) float32 normalised, intrinsics (N, 3, 3) in network-input pixels."""
        feeds = {
            "images": np.ascontiguousarray(images, dtype=np.float32),
            "intrinsics": np.ascontiguousarray(intrinsics, dtype=np.float32),
        }
        scores, labels, boxes, rotations, translations = self.session.run(list(OUTPUT_NAMES), feeds)
        return EngineOutputs(scores, labels.astype(np.int64), boxes, rotations, translations)

    def dummy_inputs(self, batch: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """A mid-grey frame with a plausible K: what warm-up and the raw-engine benchmarks feed."""
        height, width = self.metadata.input_hw
        images = np.zeros((batch, 3, height, width), dtype=np.float32)
        focal = float(max(height, width))
        K = np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]], dtype=np.float32)
        return images, np.repeat(K[None], batch, axis=0)

    def warm_up(self, runs: int = 2, max_batch: int = 1) -> float:
        """Run the engine `runs` times at batch 1, then once at `max_batch`, so that neither the first
        request nor the first full micro-batch pays onnxruntime's allocations; returns seconds."""
        started = time.perf_counter()
        images, intrinsics = self.dummy_inputs()
        for _ in range(runs):
            self.run(images, intrinsics)
        if runs and max_batch > 1:
            self.run(*self.dummy_inputs(max_batch))
        return time.perf_counter() - started


def provider_mismatch(metadata: EngineMetadata, providers: list[str]) -> str | None:
    """Why the engine will not run as fast as its providers promise, or None.

    A graph exported for onnxruntime (fused attention, com.microsoft.MultiHeadAttention) loads under
    TensorRT, but TensorRT cannot build that op: onnxruntime cuts the graph around every attention block
    and runs those on another provider, so the engine works, slowly. `--target tensorrt` writes the graph
    TensorRT builds whole."""
    if TENSORRT_PROVIDER in providers and metadata.attention == ATTENTION_FUSED:
        return (
            "the engine's attention is fused for onnxruntime (tinypose.attention = fused), which TensorRT "
            "cannot build; it runs outside TensorRT. For TensorRT, export with `tinypose export --target "
            "tensorrt`"
        )
    return None


def load_engine(
    path: Path | str,
    providers: list[str],
    intra_op_threads: int = 0,
    spin: bool = True,
    spin_between_calls: bool = True,
) -> Engine:
    """Open an engine with the available subset of `providers` (see settings.resolve_providers).

    The defaults are onnxruntime's own (the fastest for back-to-back calls, what the raw-engine benchmarks
    measure); the service passes its settings, which stop the spinning between calls."""
    import onnxruntime as ort

    from service.settings import resolve_providers

    available = ort.get_available_providers()
    return Engine(path, resolve_providers(providers, available), intra_op_threads, spin, spin_between_calls)
