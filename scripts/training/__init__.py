"""Training code for the reference models (torch; the ``train`` extra). Not part of the
runtime package: inference runs the exported ONNX through onnxruntime."""
