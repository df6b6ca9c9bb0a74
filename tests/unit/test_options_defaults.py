"""The settings are the one source of defaults: the option objects built from a default
:class:`Settings` (what the CLI, the worker and the API pass down) equal the dataclasses'
own defaults and the pose function's (which a library caller gets), so a default changed in
one place and not the others fails here."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from hdmap.bundle.fs import Limits
from hdmap.bundle.open import ReadOptions
from hdmap.config import Settings, load_settings
from hdmap.pipeline.evidence import EvidenceOptions
from hdmap.pipeline.poses import frame_poses
from hdmap.pipeline.run import PipelineOptions
from hdmap.service.options import pipeline_options, read_options


@pytest.fixture
def defaults(monkeypatch: pytest.MonkeyPatch) -> Settings:
    import os

    for k in list(os.environ):
        if k.startswith("HDMAP_"):
            monkeypatch.delenv(k)
    return load_settings()


def test_read_options_from_default_settings_equal_the_dataclass_defaults(
        defaults: Settings) -> None:
    assert read_options(defaults) == ReadOptions()
    assert read_options(defaults).limits == Limits()


def test_pipeline_options_from_default_settings_equal_the_dataclass_defaults(
        defaults: Settings) -> None:
    # evidence images are the service's (on by default: HDMAP_EVIDENCE); a library caller
    # of the pipeline keeps none unless it asks, with the same defaults
    opts = pipeline_options(defaults)
    assert dataclasses.replace(opts, evidence=None) == PipelineOptions()
    assert opts.evidence == EvidenceOptions()


def test_frame_poses_defaults_equal_the_read_options(defaults: Settings) -> None:
    sig = inspect.signature(frame_poses).parameters
    ro = read_options(defaults)
    assert sig["provider_preference"].default == ro.gnss_provider_preference
    assert sig["max_gap_s"].default == ro.max_gnss_gap_s


def test_a_setting_changes_the_options(monkeypatch: pytest.MonkeyPatch,
                                       defaults: Settings) -> None:
    monkeypatch.setenv("HDMAP_MAX_RANGE_M", "25")
    monkeypatch.setenv("HDMAP_GNSS_PROVIDER_PREFERENCE", '["FLP", "GPS"]')
    monkeypatch.setenv("HDMAP_DELETE_RULE", "visible")
    monkeypatch.setenv("HDMAP_EVIDENCE", "false")
    opts = pipeline_options(load_settings())
    assert opts.max_range_m == 25.0 and opts.params.delete_rule == "visible"
    assert opts.read.gnss_provider_preference == ("FLP", "GPS")
    changed = {f.name for f in dataclasses.fields(PipelineOptions)
               if getattr(opts, f.name) != getattr(PipelineOptions(), f.name)}
    assert changed == {"max_range_m", "params", "read"}
    monkeypatch.setenv("HDMAP_EVIDENCE", "true")
    monkeypatch.setenv("HDMAP_EVIDENCE_CROP_PX", "128")
    assert pipeline_options(load_settings()).evidence == EvidenceOptions(crop_px=128)


def test_model_loading_defaults_equal_the_settings(defaults: Settings) -> None:
    from hdmap.perception.onnx import load_models

    sig = inspect.signature(load_models).parameters
    assert sig["real_every"].default == defaults.real_detector_every
    assert sig["threads"].default == defaults.perception_threads
