"""The jit: auto|numba|python switch the EKF and the plant share (hil_runtime.jitutil.select)."""

import logging

import pytest

from hil_runtime import jitutil
from hil_runtime.errors import ConfigError

log = logging.getLogger("test.jitutil")


def _python():
    return "python kernel"


def _no_numba():
    raise ImportError("No module named 'numba'")


def _no_cache():
    raise RuntimeError("cannot cache function 'f': no locator available for file '/ro/physics.py'")


def test_python_never_builds():
    assert jitutil.select("python", _no_cache, _python, key="k.jit", what="X", noted=[], log=log) is _python


def test_auto_uses_the_build_and_falls_back_with_one_line(caplog):
    assert jitutil.select("auto", lambda: "built", _python, key="k.jit", what="X", noted=[], log=log) == "built"
    noted: list[str] = []
    with caplog.at_level(logging.INFO, logger="test.jitutil"):
        for _ in range(3):
            assert jitutil.select("auto", _no_cache, _python, key="k.jit", what="X", noted=noted, log=log) is _python
    lines = [r for r in caplog.records if r.name == "test.jitutil"]
    assert len(lines) == 1 and lines[0].levelno == logging.WARNING
    assert "X: numba could not build the kernel (RuntimeError: cannot cache" in lines[0].getMessage()
    assert "NUMBA_CACHE_DIR" in lines[0].getMessage()
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="test.jitutil"):
        assert jitutil.select("auto", _no_numba, _python, key="k.jit", what="X", noted=[], log=log) is _python
    assert [r.levelno for r in caplog.records] == [logging.INFO]
    assert "numba not installed: the X runs its pure-Python kernel" in caplog.records[0].getMessage()


@pytest.mark.parametrize(("build", "message"), [
    (_no_numba, "k.jit: 'numba' needs numba (No module named 'numba'); install it with: pip install 'hil-runtime[jit]'"),
    (_no_cache, "k.jit: 'numba': the kernel could not be built: RuntimeError: cannot cache"),
])
def test_numba_refuses_to_run_without_its_build(build, message):
    with pytest.raises(ConfigError) as exc:
        jitutil.select("numba", build, _python, key="k.jit", what="X", noted=[], log=log)
    assert message in str(exc.value)
