"""The simulator: a procedural street world, drives through it, rendered frames, the
oracle perception and the written bundles (docs/simulator.md)."""
