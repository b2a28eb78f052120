"""Build the Blender extension zip(s) with Blender's own build code.

    python .ci/build_extension.py [--platform linux-x64] [--out dist] [--wheels wheels]

1. Downloads the wheels the manifest lists (those of the chosen platforms) into the
   wheels folder with ``pip download --no-deps``, unless they are there already.
2. Copies the files git tracks into a staging folder (so nothing untracked is packaged),
   with the wheels, and, for a single platform, a manifest narrowed to it.
3. Runs ``blender_ext.py build`` (shipped inside the ``bpy`` wheel: the code behind
   ``blender --command extension build``), split per platform.

Prints the path of every zip it wrote, one per line.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# wheel platform tag -> Blender platform name
_PLATFORM_OF_TAG = (
    ("manylinux", "linux-x64"),
    ("win_amd64", "windows-x64"),
    ("macosx_", "macos"),  # arch decided below
)


def wheel_platform(filename: str) -> str | None:
    """Blender platform of a wheel file name, or None for pure-Python wheels."""
    tag = filename[:-4].split("-")[-1]
    if tag == "any":
        return None
    if tag.startswith("macosx_"):
        return "macos-arm64" if tag.endswith("arm64") else "macos-x64"
    for prefix, name in _PLATFORM_OF_TAG:
        if prefix in tag:
            return name
    raise SystemExit(f"build_extension: cannot tell the platform of wheel {filename}")


def _pip_args(filename: str) -> list[str]:
    """``pip download`` arguments that fetch exactly this wheel."""
    parts = filename[:-4].split("-")
    name, version, py_tag, _abi, plat = parts[0], parts[1], parts[2], parts[3], parts[-1]
    args = [f"{name.replace('_', '-')}=={version}"]
    if plat != "any":
        args += [f"--platform={p}" for p in plat.split(".")]
        m = re.match(r"cp(\d)(\d+)", py_tag)
        py = "3.11" if py_tag == "cp37" else f"{m.group(1)}.{m.group(2)}"
        args += [f"--python-version={py}", "--only-binary=:all:"]
    return args


def fetch_wheels(names: list[str], folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        if (folder / name).exists():
            continue
        cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps",
               "--disable-pip-version-check", "-d", str(folder), *_pip_args(name)]
        subprocess.run(cmd, check=True)
        if not (folder / name).exists():
            raise SystemExit(f"build_extension: pip did not produce {name} in {folder}")


def blender_ext_script() -> Path:
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("build_extension: the bpy package is not installed (run make test once)")
    folder = Path(list(spec.submodule_search_locations)[0])
    found = sorted(folder.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise SystemExit("build_extension: blender_ext.py not found in the bpy package")
    return found[-1]


def build(platforms: list[str] | None, out: Path, wheels: Path) -> list[Path]:
    manifest_text = (ROOT / "blender_manifest.toml").read_text()
    manifest = tomllib.loads(manifest_text)
    listed = [Path(w).name for w in manifest.get("wheels", [])]
    all_platforms = manifest.get("platforms", [])
    chosen = platforms or all_platforms
    unknown = sorted(set(chosen) - set(all_platforms))
    if unknown:
        raise SystemExit(f"build_extension: unknown platform(s) {unknown}; the manifest has "
                         f"{all_platforms}")
    needed = [w for w in listed if wheel_platform(w) in (None, *chosen)]
    fetch_wheels(needed, wheels)

    files = subprocess.run(["git", "ls-files"], cwd=ROOT, check=True, capture_output=True,
                           text=True).stdout.split()
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="primas-ext-") as tmp:
        stage = Path(tmp) / "primas"
        for f in files:
            src = ROOT / f
            if src.is_file():
                (stage / f).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, stage / f)
        (stage / "wheels").mkdir()
        for w in needed:
            shutil.copy2(wheels / w, stage / "wheels" / w)
        if platforms:
            text = re.sub(r"(?ms)^platforms = \[.*?\]", "platforms = " + repr(chosen).replace("'", '"'),
                          manifest_text)
            kept = "\n".join(f'    "./wheels/{w}",' for w in needed)
            text = re.sub(r"(?ms)^wheels = \[.*?\]", f"wheels = [\n{kept}\n]", text)
            (stage / "blender_manifest.toml").write_text(text)
        before = set(out.glob("*.zip"))
        subprocess.run([sys.executable, str(blender_ext_script()), "build", "--source-dir",
                        str(stage), "--output-dir", str(out), "--split-platforms"], check=True,
                       stdout=subprocess.DEVNULL)
    made = sorted(set(out.glob("*.zip")) - before) or sorted(out.glob("*.zip"))
    return made


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--platform", action="append", help="build only these platforms")
    p.add_argument("--out", type=Path, default=ROOT / "dist")
    p.add_argument("--wheels", type=Path, default=ROOT / "wheels")
    args = p.parse_args(argv)
    for z in build(args.platform, args.out, args.wheels):
        print(z)
    return 0


if __name__ == "__main__":
    sys.exit(main())
