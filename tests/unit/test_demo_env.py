"""The demo service's environment (hdmap.lab.demo.service_env): the shell's HDMAP_* never leak
into the demo, and ``--models`` is how a model folder gets there."""

from __future__ import annotations

from pathlib import Path

from hdmap.lab.demo import DemoOptions, service_env


def test_the_shell_settings_stay_out_and_models_go_in(tmp_path: Path) -> None:
    shell = {"PATH": "/usr/bin", "HDMAP_MAP_URL": "postgresql://elsewhere/db",
             "HDMAP_MODELS_DIR": "/somewhere/else"}
    env = service_env(DemoOptions(out=tmp_path), tmp_path / "d", tmp_path / "s", shell)
    assert env["PATH"] == "/usr/bin" and "HDMAP_MAP_URL" not in env
    assert "HDMAP_MODELS_DIR" not in env and env["HDMAP_DATA_DIR"] == str(tmp_path / "d")
    mine = tmp_path / "models-v3"
    env = service_env(DemoOptions(out=tmp_path, models=mine), tmp_path / "d", tmp_path / "s",
                      shell)
    assert env["HDMAP_MODELS_DIR"] == str(mine)
    oracle = service_env(DemoOptions(out=tmp_path, perception="oracle", models=mine),
                         tmp_path / "d", tmp_path / "s", shell)
    assert oracle["HDMAP_PERCEPTION"] == "hdmap.lab.demo:oracle_perception"
    assert "HDMAP_MODELS_DIR" not in oracle
