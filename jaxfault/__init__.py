"""jaxfault: lidar fault detection with a hybrid 3D graph-convolution + Transformer network."""

from pathlib import Path

from jaxfault.memory import keep_freed_memory

__version__ = "0.1.0"

# The shipped model (README: how it was trained and measured).
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "pretrained" / "default"

# Label ids 0..3, in this order, everywhere: datasets, logits, confusion matrices, streams.
CLASSES = ("normal", "channel_failure", "global_occlusion", "partial_occlusion")

# The model's rule, in the verifier and every report: c_model = 1 - p(normal) is its
# confidence that a sweep is faulty, and c_model >= c_thresh flags the sweep (the verifier's
# c_thresh, C_THRESH by default; docs/verifier.md: how it was chosen).
C_THRESH = 0.9


def c_model(probabilities) -> float:
    """``1 - p(normal)`` of a probability vector over :data:`CLASSES`."""
    return 1.0 - float(probabilities[0])


def flags_fault(probabilities, c_thresh: float = C_THRESH) -> bool:
    """Whether the model flags the sweep: ``c_model >= c_thresh``."""
    return c_model(probabilities) >= c_thresh


__all__ = [
    "CLASSES",
    "C_THRESH",
    "DEFAULT_MODEL",
    "__version__",
    "c_model",
    "flags_fault",
    "keep_freed_memory",
]
