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


# Headless Blender: a throw-away user profile, set before bpy is first imported.
_BLENDER_PROFILE = None


def _blender_profile() -> Path:
    global _BLENDER_PROFILE
    if _BLENDER_PROFILE is None:
        import os
        import tempfile

        _BLENDER_PROFILE = Path(tempfile.mkdtemp(prefix="primas-blender-"))
        os.environ.setdefault("BLENDER_USER_RESOURCES", str(_BLENDER_PROFILE / "profile"))
    return _BLENDER_PROFILE


@pytest.fixture(scope="session")
def bpy_module():
    """The real ``bpy`` module (skips where it is not installed)."""
    _blender_profile()
    return pytest.importorskip("bpy", reason="bpy (headless Blender) is not installed")


@pytest.fixture(scope="session")
def addon(bpy_module):
    """The add-on enabled straight from the checkout through a local 'dev' repository.

    Returns the add-on's module name (``bl_ext.<repo>.primas``).
    """
    import addon_utils

    bpy = bpy_module
    repo_dir = _blender_profile() / "dev_repo"
    repo_dir.mkdir(exist_ok=True)
    link = repo_dir / "primas"
    if not link.exists():
        link.symlink_to(ROOT, target_is_directory=True)
    bpy.ops.preferences.extension_repo_add(
        name="primas_dev", type="LOCAL", use_custom_directory=True, custom_directory=str(repo_dir)
    )
    repo = next(r for r in bpy.context.preferences.extensions.repos if r.name == "primas_dev")
    name = f"bl_ext.{repo.module}.primas"
    mod = addon_utils.enable(name, default_set=True, handle_error=None)
    if mod is None:
        raise RuntimeError(f"could not enable the add-on {name} from {ROOT}")
    yield name
    addon_utils.disable(name)


@pytest.fixture
def empty_scene(bpy_module):
    """A fresh empty scene (keeps enabled add-ons, unlike read_factory_settings)."""
    bpy_module.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return bpy_module.context.scene
