"""Settings -> the options every face passes down: the one place where defaults meet."""

from __future__ import annotations

from typing import TYPE_CHECKING

from hdmap.bundle.fs import Limits
from hdmap.bundle.open import ReadOptions
from hdmap.config import Settings

if TYPE_CHECKING:
    from hdmap.pipeline.evidence import EvidenceOptions
    from hdmap.pipeline.run import PipelineOptions


def read_options(s: Settings) -> ReadOptions:
    return ReadOptions(gnss_provider_preference=tuple(s.gnss_provider_preference),
                       max_gnss_gap_s=s.max_gnss_gap_s,
                       limits=Limits(max_bundle_bytes=s.max_bundle_bytes,
                                     max_zip_ratio=s.max_zip_ratio,
                                     max_uncompressed_bytes=s.max_inflated_bytes))


def pipeline_options(s: Settings) -> PipelineOptions:
    from hdmap.geo.level import LevelOptions
    from hdmap.mapping.types import Params
    from hdmap.pipeline.run import PipelineOptions  # heavy: only the faces that map import it

    return PipelineOptions(read=read_options(s), params=Params(
                               delete_rule=s.delete_rule, apply_mode=s.apply_mode,
                               refit_every=s.refit_every, refit_tolerance=s.refit_tolerance),
                           keyframe_every_s=s.keyframe_every_s,
                           keyframe_every_m=s.keyframe_every_m,
                           min_confidence=s.min_confidence, max_range_m=s.max_range_m,
                           max_h_acc_m=s.max_h_acc_m, align=s.align,
                           level=LevelOptions() if s.level_attitude else None,
                           evidence=evidence_options(s) if s.evidence else None)


def evidence_options(s: Settings) -> EvidenceOptions:
    from hdmap.pipeline.evidence import EvidenceOptions

    return EvidenceOptions(crop_px=s.evidence_crop_px, keyframe_px=s.evidence_keyframe_px,
                           view_every=s.evidence_view_every,
                           jpeg_quality=s.evidence_jpeg_quality,
                           max_share=s.evidence_max_share)
