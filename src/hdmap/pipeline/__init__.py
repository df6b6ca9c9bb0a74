"""The pipeline: read a session bundle, perceive its frames, map what was seen.

``run`` is the one orchestration (perception stage and mapping stage), ``poses`` the frame
poses of a session (GNSS and attitude fused and levelled), ``gates`` the plausibility gates
on located detections, ``codec`` the perceived session as bytes (the hand-off between the
two stages). Imports only the layers below (perception, store, mapping, bundle, geo) through
:mod:`hdmap.ports`; nothing here imports the service, the faces or the lab.
"""
