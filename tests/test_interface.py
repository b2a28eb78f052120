"""The public interface: what users' scripts and shell commands rely on.

Moving code between modules must never break these; each test fails if a name, a
subcommand or an option goes.
"""

import argparse
import importlib
import subprocess
import sys

import pytest

from conftest import ROOT

#: module → the names users import from it
PUBLIC_NAMES = {
    "core": [
        "detect_markers", "MarkerImages", "estimator_names", "reconstruct_frame", "Points3D",
        "Camera", "CameraSet", "load_calibration", "save_calibration",
        "PrimasError", "InputError", "ImageError", "FileFormatError", "CalibrationError",
        "ReconstructionError", "ProtocolError", "MissingFileError", "UndecodableFileError",
    ],
    "core.formats.markers3d": ["read_markers", "write_markers"],
    "core.formats.observations_csv": ["Observations2D", "read_observations",
                                      "write_observations"],
    "core.cli": ["main"],
}

ESTIMATORS = ["centroid", "circle", "bewri", "ring", "weighted", "weighted-boundary",
              "interpolated", "interpolated-rows", "model"]

#: subcommand → (positional arguments with their choices, every option string)
COMMANDS = {
    "calibrate": (
        [("method", ("ball", "dlt", "floor", "link", "plate", "stick")), ("observations", None)],
        "--out --size --intrinsics --control --grid --spacing --offset --object "
        "--fix-intrinsics --free --classical --loss --f-scale --reject-k --initial --rod "
        "--rod-length --distances --focal --min-frames --calibration --lframe --parts "
        "--link-world"),
    "demo": ([], "--out --quick --fig3-samples --renders --quiet"),
    "detect": ([("image", None)], "--method --threshold --selection --min-area --max-area "
               "--min-circularity --drop-border --mask --bits"),
    "fig3": ([], "--out --samples --methods --radii --bits --seed --comparator --no-plot"),
    "host": ([], "--calibration --listen --markerset --record --osc --rate --deadline "
             "--camera-timeout --lead --figure --max-lag --unguided --matcher --duration "
             "--report-every --quiet"),
    "node": ([], "--source --camera --to --fps --frames --duration --threshold --method "
             "--min-area --simulate-loss --seed --join-timeout --no-skip --quiet"),
    "reconstruct": ([("observations", None)], "--calibration --out --matcher --markerset "
                    "--rate --gate-px --min-rays --fill-gaps --lowpass"),
    "render": ([("scene", None)], "--out --cameras --frames --samples --quiet"),
    "rotor": ([("input", None)], "--calibration --out --rotor --rate --method --orders --up "
              "--no-plots"),
}


@pytest.mark.parametrize("module", sorted(PUBLIC_NAMES))
def test_public_names_import(module):
    mod = importlib.import_module(module)
    missing = [name for name in PUBLIC_NAMES[module] if not hasattr(mod, name)]
    assert not missing, f"{module} lost {missing}"


def test_errors_are_one_family():
    import core

    for name in ("InputError", "ImageError", "FileFormatError", "CalibrationError",
                 "ReconstructionError", "ProtocolError", "MissingFileError",
                 "UndecodableFileError"):
        assert issubclass(getattr(core, name), core.PrimasError), name
    assert issubclass(core.MissingFileError, (core.InputError, FileNotFoundError))


def test_estimator_names_unchanged():
    import core

    assert core.estimator_names() == ESTIMATORS


def _subcommands():
    from core.cli import build_parser

    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_every_subcommand_and_option_is_there():
    found = _subcommands()
    assert set(COMMANDS) <= set(found), f"missing subcommands {set(COMMANDS) - set(found)}"
    for name, (positionals, options) in COMMANDS.items():
        actions = [a for a in found[name]._actions if not isinstance(a, argparse._HelpAction)]
        have = {s for a in actions for s in a.option_strings}
        lost = set(options.split()) - have
        assert not lost, f"primas {name} lost the options {sorted(lost)}"
        pos = [(a.dest, tuple(a.choices) if a.choices else None)
               for a in actions if not a.option_strings]
        assert pos == positionals, f"primas {name} positionals changed: {pos}"


def test_the_top_level_options_are_there():
    """``primas --help`` and ``primas --version`` (the version and the tested Blender
    versions, :data:`core.cli.command.TESTED_BLENDER`)."""
    from core.cli import build_parser
    from core.cli.command import TESTED_BLENDER

    have = {s for a in build_parser()._actions for s in a.option_strings}
    assert {"--help", "--version"} <= have
    assert len(TESTED_BLENDER) >= 2


@pytest.mark.parametrize("how", ["module", "script"])
def test_the_command_starts(how):
    """``python -m core.cli`` and the ``primas`` entry point (``core.cli:main``) both run."""
    if how == "module":
        cmd = [sys.executable, "-m", "core.cli", "--help"]
    else:
        cmd = [sys.executable, "-c", "import sys; from core.cli import main; sys.exit(main())",
               "--help"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    for name in COMMANDS:
        assert name in run.stdout


def test_entry_point_is_declared():
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["scripts"]["primas"] == "core.cli:main"
