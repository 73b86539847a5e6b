"""pytest configuration of the parity suite: `insta_dm` must be importable (build it with
-DINSTA_DM_BUILD_PYTHON=ON and run with PYTHONPATH=<build>/python). A missing module is an error,
never a skip: the suite must not pass by testing nothing."""
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)  # reference_impl, helpers

try:
    import insta_dm  # noqa: F401
except ImportError as e:  # pragma: no cover - a configuration error, reported loudly
    raise ImportError(
        "tests/python needs the insta_dm extension: configure with -DINSTA_DM_BUILD_PYTHON=ON, build the "
        "'insta_dm_python' target and run with PYTHONPATH=<build>/python /usr/bin/python3 -m pytest tests/python"
    ) from e
