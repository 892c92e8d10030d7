"""jaxfault: lidar fault detection with a hybrid 3D graph-convolution + Transformer network."""

__version__ = "0.1.0"

# Label ids 0..3, in this order, everywhere: datasets, logits, confusion matrices, streams.
CLASSES = ("normal", "channel_failure", "global_occlusion", "partial_occlusion")

__all__ = ["CLASSES", "__version__"]
