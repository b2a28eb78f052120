"""Shared fixtures. tests/ has no __init__.py on purpose: the repository root is a Blender
extension package, and pytest must never import it as a package."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    """The real recorded sample files in ``../shared/data`` (skip where absent)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real sample files not found at {SHARED_DATA} (../shared/data is absent)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def rng_seed() -> int:
    return 20261212
