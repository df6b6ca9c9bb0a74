"""Perception adapters over onnxruntime: the detector and depth models users export, their
manifests, ground-plane ranging, and :class:`OnnxPerception` (the ``Perception`` port)."""
