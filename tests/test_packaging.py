"""What ``pip install .`` puts into site-packages: ``spm`` and ``spm_builtins`` only.

The built-in plugins live in the repository's top-level folders ``backends/``, ``subtasks/`` and
``primitives/``; pyproject.toml's package-dir mapping installs them as ``spm_builtins.*``, so no
package named ``backends`` (which any other project might also install) lands in site-packages.
The wheel is built offline from a copy of the sources (``--no-build-isolation``: the test extra
brings setuptools), and its file list is what pip would install.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from conftest import ROOT

SOURCES = ("pyproject.toml", "README.md", "spm", "backends", "subtasks", "primitives")


def build_wheel(tmp_path: Path) -> Path:
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy(ROOT / name, src / name)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--disable-pip-version-check", "-q", "-w", str(tmp_path / "dist"), str(src)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (wheel,) = (tmp_path / "dist").glob("spm_automation-*.whl")
    return wheel


def test_the_wheel_installs_spm_and_spm_builtins_and_nothing_else_at_the_top(tmp_path):
    with zipfile.ZipFile(build_wheel(tmp_path)) as wheel:
        names = wheel.namelist()
    top = {name.split("/")[0] for name in names}
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert top - dist_info == {"spm", "spm_builtins"}, sorted(top)
    for builtin in ("spm_builtins/backends/dryrun/plugin.py", "spm_builtins/subtasks/blunt_dissection/plugin.py", "spm_builtins/primitives/plugin.py", "spm/console/static/index.html"):
        assert builtin in names, f"{builtin} is missing from the wheel"
    packaged = {name.removesuffix("/__init__.py").replace("/", ".") for name in names if name.endswith("/__init__.py")}
    in_tree = {".".join(("spm_builtins",) + p.parent.relative_to(ROOT).parts) for folder in ("backends", "subtasks", "primitives") for p in (ROOT / folder).rglob("__init__.py")}
    in_tree |= {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "spm").rglob("__init__.py")}
    assert in_tree <= packaged, f"packages of the tree missing from pyproject.toml's list: {sorted(in_tree - packaged)}"
