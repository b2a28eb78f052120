"""The ezc3d reference figures of every shared C3D file (``c3d/`` and ``c3d-extra/``), and the
one file ezc3d misreads, with what is read from it instead and why.

Not a test module: test_c3d.py, test_c3d_channels.py and test_import_markers.py import it.
"""

import json

#: ``reference-ezc3d.json`` figures that ezc3d 1.7 gets wrong, replaced by what the file holds.
#: MotionAnalysis-evart.c3d: ANALOG:RATE is 1000 Hz at POINT:RATE 60 Hz, and ezc3d steps
#: floor(1000 / 60) = 16 analog samples a frame; the header says 17 (word 10) and 476 = 28 × 17
#: analog values a frame (word 3), the data fill the file to its last block with 17 (328
#: bytes spare; 13 936 with 16), and only with 17 are the trajectories smooth. ezc3d's 5 271
#: valid samples and its sums are those of the 16-sample layout (test_c3d_channels.py decodes
#: it and gets them exactly); the file itself marks every marker of its last 24 frames
#: missing (0, 0, 0, -1), so 4 669 samples are valid. The file is also DEC, not Intel, as the
#: table says: byte 4 of its parameter section is 85, and its header floats read right only
#: as VAX F floats (scale 0.0681 and 60 Hz; as IEEE the scale would be -5.3e-36).
EZC3D_MISREADS = {
    "MotionAnalysis-evart.c3d": {
        "processor": "DEC",
        "valid_samples": 4669,
        "sum_valid_xyz": [-252956.40421987008, 1285138.9939606218, 3173064.4949805806],
        "analog_rate": 1020.0,
        "analog_samples": 243 * 17,
    }
}


def references(shared_data):
    """``[(path, figures)]`` of every shared C3D file, with :data:`EZC3D_MISREADS` applied
    (``figures["ezc3d"]`` keeps ezc3d's own figures)."""
    out = []
    for folder in ("c3d", "c3d-extra"):
        table = json.loads((shared_data / folder / "reference-ezc3d.json").read_text())
        assert {r["file"] for r in table} == {p.name for p in (shared_data / folder).glob("*.c3d")}
        for ref in table:
            figures = dict(ref, **EZC3D_MISREADS.get(ref["file"], {}), ezc3d=ref)
            out.append((shared_data / folder / ref["file"], figures))
    return out
