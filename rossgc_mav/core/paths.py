"""Where the data the product ships lives: vehicles/, certificates/, policies/.

A source checkout (an editable install, or running from the tree) uses the checkout's folders, so a
``rossgc certify --out certificates/...`` is seen at once. A plain ``pip install .`` installs the
same folders as data files under ``<prefix>/share/rossgc-mav/`` (pyproject's data-files), which is
where they are found then. Flight logs and training runs go under the working directory (``RUNS``).
"""
from __future__ import annotations

import sysconfig
from pathlib import Path

_SHIPPED = ("vehicles", "certificates", "policies")


def _data_root() -> Path:
    checkout = Path(__file__).resolve().parents[2]
    if (checkout / "pyproject.toml").is_file() and all((checkout / d).is_dir() for d in _SHIPPED):
        return checkout
    installed = Path(sysconfig.get_path("data")) / "share" / "rossgc-mav"
    if all((installed / d).is_dir() for d in _SHIPPED):
        return installed
    raise RuntimeError(f"rossgc-mav's shipped data (vehicles/, certificates/, policies/) is neither in a source "
                       f"checkout at {checkout} nor installed at {installed}; reinstall the package")


DATA_ROOT = _data_root()
VEHICLES = DATA_ROOT / "vehicles"
CERTIFICATES = DATA_ROOT / "certificates"
POLICIES = DATA_ROOT / "policies"
DEFAULT_VEHICLE = VEHICLES / "iris.toml"
RUNS = Path("runs")  # relative: under the working directory
