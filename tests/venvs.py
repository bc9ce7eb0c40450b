"""A fresh virtual environment with radarmap installed by pip the way the README says (the core,
without extras) and the example plugin beside it: what a newcomer's machine has."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "radarmap-example-plugin"
#: pip installs radarmap's dependencies (numpy, scipy, numba, ...) from the local index and cache
PIP_TIMEOUT_S = 1200
RUN_TIMEOUT_S = 600
NOT_SOURCES = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "dist", "out")


def copy_sources(tmp: Path) -> tuple[Path, Path]:
    """radarmap's working tree (what its pyproject packages) and the example, copied so that
    their builds write nothing into the checkout."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    source = tmp / "radarmap"
    source.mkdir()
    for name in ("pyproject.toml", project["project"]["readme"]):
        shutil.copy2(REPO / name, source / name)
    for folder in sorted({Path(p).parts[0] for p in project["tool"]["setuptools"]["package-dir"].values()}):
        shutil.copytree(REPO / folder, source / folder, ignore=NOT_SOURCES)
    example = tmp / EXAMPLE.name
    shutil.copytree(EXAMPLE, example, ignore=NOT_SOURCES)
    return source, example


def fresh_virtualenv(path: Path) -> tuple[Path, list[str]]:
    """A new virtual environment and the pip command that installs into it: this interpreter's
    pip with ``--python`` (pip >= 22.3), which spares installing pip into it, else its own."""
    pip_version = subprocess.run([sys.executable, "-m", "pip", "--version"], capture_output=True, text=True)
    major_minor = tuple(int(x) for x in re.findall(r"pip (\d+)\.(\d+)", pip_version.stdout)[0]) if (
        pip_version.returncode == 0) else (0, 0)
    outer = major_minor >= (22, 3)
    subprocess.run([sys.executable, "-m", "venv", *(["--without-pip"] if outer else []), str(path)],
                   check=True, timeout=PIP_TIMEOUT_S)
    python = path / ("Scripts" if os.name == "nt" else "bin") / "python"
    return python.parent, ([sys.executable, "-m", "pip", "--python", str(python)] if outer
                           else [str(python), "-m", "pip"])


def completed(args: list[str], **kwargs) -> subprocess.CompletedProcess:
    process = subprocess.run(args, capture_output=True, text=True, **kwargs)
    assert process.returncode == 0, f"{' '.join(args)} exited {process.returncode}:\n{process.stdout}\n{process.stderr}"
    return process


def install(tmp: Path) -> tuple[Path, Path, dict[str, str]]:
    """A fresh virtual environment in ``tmp`` with radarmap (no extras) and the example installed
    by pip; returns ``tmp``, its bin folder and the environment its commands run in (entry
    points loaded)."""
    source, example = copy_sources(tmp)
    bin_dir, pip = fresh_virtualenv(tmp / "venv")
    env = {k: v for k, v in os.environ.items()
           if k not in ("RADARMAP_DISABLE_PLUGIN_AUTOLOAD", "RADARMAP_LOAD_PLUGINS", "PYTHONPATH", "PYTHONHOME")}
    # --no-compile: the modules a command imports are compiled when first imported, not all at install
    completed([*pip, "install", "--no-compile", "--disable-pip-version-check", str(source), str(example)],
              env=env, timeout=PIP_TIMEOUT_S)
    return tmp, bin_dir, env
