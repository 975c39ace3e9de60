"""The layer contracts in pyproject.toml ([tool.importlinter]) hold for the tree as it is: no import
from the runtime into sim/certify, none from sim/certify into flight/gcs/apps, one-way layers inside
rossgc_mav. import-linter reads the imports statically, indirect ones included."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_LINT = ("from importlinter.cli import lint_imports; import sys; "
         "sys.exit(lint_imports(config_filename=sys.argv[1], no_cache=True, no_logo=True))")


def _lint(config: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", _LINT, str(config)], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def test_the_shipped_layer_contracts_are_kept():
    r = _lint(ROOT / "pyproject.toml")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout


def test_a_contract_the_tree_breaks_is_reported(tmp_path):
    """The check can fail: the service does import the core, so forbidding it must break."""
    cfg = tmp_path / "contracts.toml"
    cfg.write_text('[tool.importlinter]\nroot_packages = ["rossgc_mav"]\n\n[[tool.importlinter.contracts]]\n'
                   'name = "apps without core (false)"\ntype = "forbidden"\nsource_modules = ["rossgc_mav.apps"]\n'
                   'forbidden_modules = ["rossgc_mav.core"]\n')
    r = _lint(cfg)
    assert r.returncode != 0 and "BROKEN" in r.stdout, r.stdout[-2000:]
