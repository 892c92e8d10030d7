"""Network layers: deformable-kernel graph convolution, pooling, Transformer, set abstraction."""
