"""Shared fixtures. Entry-point plugins are switched off so that whatever is installed in the
environment cannot change a test's result."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ["RADARMAP_DISABLE_PLUGIN_AUTOLOAD"] = "1"
os.environ["RADARMAP_PROGRESS"] = "0"

import radarmap  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = Path(os.environ.get("RADARMAP_REAL_DATA", REPO.parent / "shared" / "data" / "real"))
OXFORD = REAL_DATA / "oxford-radar-robotcar-tiny"


def require(path: Path) -> Path:
    """Skip the calling test unless ``path`` exists (the real data live beside the checkout)."""
    if not path.exists():
        pytest.skip(f"real data not found at {path}")
    return path


@pytest.fixture
def oxford_path() -> Path:
    return require(OXFORD / "radar").parent


@pytest.fixture
def host() -> radarmap.PluginHost:
    return radarmap.PluginHost(load_entrypoints=False)


@pytest.fixture
def context() -> radarmap.BuildContext:
    return radarmap.BuildContext(grid=radarmap.GridSpec(), rng=np.random.default_rng(0))



@pytest.fixture(scope="session")
def fresh_install(tmp_path_factory):
    """radarmap installed by pip, without extras, with the example plugin, in a new virtual environment."""
    from venvs import install

    return install(tmp_path_factory.mktemp("fresh_install"))
