"""Make ``maglev_opt`` importable when the package is not installed."""

import sys
from pathlib import Path

try:
    import maglev_opt  # noqa: F401
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes more than a few seconds")
