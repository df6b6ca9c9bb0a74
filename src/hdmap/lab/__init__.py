"""The lab: the simulator (``sim``), the benchmarks (``bench``) and the demo. Tools to make
and score data, not part of the shipped service: only the ``hdmap`` commands (``hdmap.cli``)
and ``scripts/`` import them; no other shipped module does (an import-linter contract)."""
