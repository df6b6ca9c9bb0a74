"""Loading a perception plug-in (``HDMAP_PERCEPTION=module:factory``): a plug-in that
cannot be imported is the operator's configuration problem (``config.bad_perception``), but
a process being stopped during the import is not. Celery terminates a task whose broker
connection was lost; billiard's SIGTERM handler raises ``SystemExit`` in the pool child, and
when that lands inside a pybind11 module's import (onnxruntime's) it comes out as
``ImportError: initialization failed``. Recorded as a bad setting, the job failed for good
(seen in ``tests/reliability/test_faults.py``'s Redis restart); it must stop the process, so
that the task is delivered again."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hdmap.config import load_settings
from hdmap.errors import ConfigError, InfraError, interruption
from hdmap.service.context import load_perception

# what pybind11 does when the module's initialisation raises (PYBIND11_CATCH_INIT_EXCEPTIONS)
INTERRUPTED = '''
try:
    raise SystemExit(-241)  # billiard: sys.exit(-(256 - SIGTERM)) in the signal handler
except SystemExit as stop:
    raise ImportError("initialization failed") from stop
'''
BROKEN = 'raise ImportError("No module named \'onnxruntime_pybind11_state\'")\n'
FINE = 'def factory(settings):\n    return "a perception"\n'


@pytest.fixture
def plugins(tmp_path: Path) -> Iterator[Path]:
    for name, body in {"pl_interrupted": INTERRUPTED, "pl_broken": BROKEN,
                       "pl_fine": FINE}.items():
        (tmp_path / f"{name}.py").write_text(body)
    sys.path.insert(0, str(tmp_path))
    yield tmp_path
    sys.path.remove(str(tmp_path))
    for name in ("pl_interrupted", "pl_broken", "pl_fine"):
        sys.modules.pop(name, None)


def test_a_stop_during_the_import_stops_the_process(plugins: Path) -> None:
    with pytest.raises(SystemExit) as got:
        load_perception(load_settings(perception="pl_interrupted:factory"))
    assert got.value.code == -241
    # a new SystemExit, raised from the import error: no loop in the chain of causes
    cause = got.value.__cause__
    assert isinstance(cause, ImportError) and isinstance(cause.__cause__, SystemExit)
    assert cause.__cause__ is not got.value and cause.__cause__.__cause__ is None


def test_a_plugin_that_cannot_be_imported_is_a_configuration_error(plugins: Path) -> None:
    with pytest.raises(ConfigError) as got:
        load_perception(load_settings(perception="pl_broken:factory"))
    assert got.value.code == "config.bad_perception"
    assert "onnxruntime_pybind11_state" in str(got.value)
    with pytest.raises(ConfigError):
        load_perception(load_settings(perception="pl_fine:no_such_factory"))
    assert load_perception(load_settings(perception="pl_fine:factory")) == "a perception"


def test_interruption_follows_causes_and_contexts() -> None:
    stop = KeyboardInterrupt()
    try:
        try:
            raise stop
        except KeyboardInterrupt:
            raise ValueError("while stopping") from None  # context suppressed, cause None
    except ValueError as plain:
        assert interruption(plain) is None
    outer = ImportError("initialization failed")
    middle = RuntimeError("wrapped")
    middle.__context__ = stop
    outer.__cause__ = middle
    assert interruption(outer) is stop
    assert interruption(InfraError("db down", "infra.database")) is None
    closing = RuntimeError("generator closed")
    closing.__cause__ = GeneratorExit()
    assert interruption(closing) is None  # only a stop of the process counts
    loop = ValueError("a")
    loop.__context__ = ValueError("b")
    loop.__context__.__context__ = loop
    assert interruption(loop) is None  # a cycle ends
