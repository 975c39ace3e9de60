"""A plain (non-editable) ``pip install .`` works on its own: the package and its shipped data
(vehicles, certificates, policies) are found outside the source tree, and ``rossgc fly`` flies."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_SKIP = shutil.ignore_patterns(".git", "runs", "__pycache__", "build", "*.egg-info", ".pytest_cache")


def test_a_plain_install_finds_its_data_and_flies(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=_SKIP)  # a copy, so the build leaves nothing in the checkout
    env_dir = tmp_path / "venv"
    # the venv sees the machine's packages (numpy, pymavlink, ...) but gets its own rossgc-mav
    venv.EnvBuilder(system_site_packages=True, with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                    "--no-build-isolation", str(src)], check=True, timeout=600)
    shutil.rmtree(src)  # nothing may depend on the source tree any more
    where = tmp_path / "elsewhere"
    where.mkdir()
    probe = subprocess.run([str(py), "-c", "import json, rossgc_mav; from rossgc_mav.core import paths; "
                            "print(json.dumps([rossgc_mav.__file__, str(paths.DATA_ROOT)]))"],
                           cwd=where, capture_output=True, text=True, check=True, timeout=120)
    module_file, data_root = json.loads(probe.stdout)
    assert Path(module_file).is_relative_to(env_dir) and Path(data_root).is_relative_to(env_dir), probe.stdout
    for name in ("vehicles/iris.toml", "vehicles/iris-codesign.toml", "certificates/iris.json", "policies/iris.npz"):
        assert (Path(data_root) / name).is_file(), name
    fly = subprocess.run([str(env_dir / "bin" / "rossgc"), "fly", "--short", "--no-report", "--jobs", "1"],
                         cwd=where, capture_output=True, text=True, timeout=600)
    assert fly.returncode == 0, fly.stdout[-3000:] + fly.stderr[-3000:]
    assert "PD+NN" in fly.stdout, fly.stdout
    assert list((where / "runs").glob("*/*.mcap")), "no flight log under the working directory's runs/"
