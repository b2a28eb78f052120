"""The rotor model: its markers carry exactly the angles it reports (checked with formulas of
their own here), the prescribed harmonics, tower motion, cameras imaging the markers at
2–4 px, and validation."""

import numpy as np
import pytest

from core.errors import FileFormatError, InputError
from core.rotor.model import BladeSpec, RotorModel, paper_blades, simulate
from core.synth.rotor import observe_markers, rod_recording, rotor_cameras


@pytest.fixture(scope="module")
def truth():
    return simulate(RotorModel(), 400, rate=50.0)


def _index(tr, name):
    return tr.names.index(name)


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def test_layout_and_shapes(truth):
    m = truth.model
    B, S = m.n_blades, len(m.stations)
    assert truth.markers.shape == (400, 4 + m.hub_markers + B * (2 * S + 1), 3)
    assert truth.flap_deg.shape == (400, B) and truth.chord_deg.shape == (400, B, S)
    assert len(set(truth.names)) == len(truth.names)
    np.testing.assert_allclose(truth.time[1] - truth.time[0], 0.02)


def test_flap_is_the_angle_between_axis_and_blade_minus_90(truth):
    for b in range(truth.model.n_blades):
        code = truth.markers[:, _index(truth, f"blade{b + 1}_code")]
        d = _unit(code - truth.centre)
        flap = np.degrees(np.arccos(np.sum(truth.axis * d, axis=1))) - 90.0
        np.testing.assert_allclose(flap, truth.flap_deg[:, b], atol=1e-9)
        # the chord-pair midpoints lie on the same line through the hub centre
        for j in range(len(truth.model.stations)):
            mid = 0.5 * (truth.markers[:, _index(truth, f"blade{b + 1}_s{j}le")] +
                         truth.markers[:, _index(truth, f"blade{b + 1}_s{j}te")])
            np.testing.assert_allclose(_unit(mid - truth.centre), d, atol=1e-12)


def test_blades_differ_as_on_the_paper_turbine(truth):
    b1, b2 = paper_blades(2)
    assert b2.offset_deg - b1.offset_deg == 180.0
    assert b2.flap_mean_deg != b1.flap_mean_deg and b1.code != b2.code
    mean = truth.flap_deg.mean(axis=0)
    np.testing.assert_allclose(mean, [b1.flap_mean_deg, b2.flap_mean_deg], atol=0.02)
    # the harmonics are of each blade's own azimuth: the 1P parts are 180° apart in time
    t = truth.time
    z = [np.mean((truth.flap_deg[:, b] - mean[b]) * np.exp(-2j * np.pi * 1.0 * t))
         for b in range(2)]
    assert abs(np.degrees(np.angle(z[1] / z[0])) % 360 - 180) < 1.0
    assert abs(2 * abs(z[1]) / (2 * abs(z[0])) - 0.45 / 0.30) < 0.05


def test_lead_lag_torsion_and_azimuth(truth):
    m = truth.model
    a, u, v = m.plane_basis()
    no_tower = simulate(RotorModel(tower=()), 400)
    assert np.allclose(no_tower.axis, a)
    for b in range(m.n_blades):
        d = _unit(no_tower.markers[:, _index(no_tower, f"blade{b + 1}_code")] - no_tower.centre)
        inplane = np.degrees(np.arctan2(d @ v, d @ u))
        lag = (inplane - no_tower.azimuth_deg - m.blades[b].offset_deg + 180) % 360 - 180
        np.testing.assert_allclose(lag, no_tower.lead_lag_deg[:, b], atol=1e-9)
        # chord angle: the LE − TE vector against the direction of rotation
        for j in range(len(m.stations)):
            q = (no_tower.markers[:, _index(no_tower, f"blade{b + 1}_s{j}le")] -
                 no_tower.markers[:, _index(no_tower, f"blade{b + 1}_s{j}te")])
            n = _unit(a - (d @ a)[:, None] * d)
            tau = np.cross(n, d) * -1
            tau = _unit(tau)
            got = np.degrees(np.arctan2(np.sum(q * n, 1), np.sum(q * tau, 1)))
            np.testing.assert_allclose(got, no_tower.chord_deg[:, b, j], atol=1e-9)
    np.testing.assert_allclose(no_tower.torsion_deg, no_tower.chord_deg[:, :, -1] -
                               no_tower.chord_deg[:, :, 0])
    # blade 1 starts up and the azimuth advances 360° per revolution
    assert no_tower.azimuth_deg[0] == 0.0
    np.testing.assert_allclose(np.diff(np.unwrap(np.radians(no_tower.azimuth_deg))),
                               2 * np.pi * m.rate_hz / 50.0)


def test_hub_ring_and_tower_motion(truth):
    m = truth.model
    hub = truth.markers[:, [_index(truth, f"hub{k}") for k in range(m.hub_markers)]]
    w = hub - truth.centre[:, None]
    np.testing.assert_allclose(np.einsum("fkj,fj->fk", w, truth.axis), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(w, axis=2), m.hub_radius)
    # the tower stands downwind of the rotor (behind it, seen from the cameras)
    assert (m.tower_top() - np.asarray(m.hub)) @ m.axis_rest() < -1.0
    # the nacelle markers move with the tower top only (mm), rigidly
    nac = truth.markers[:, :4]
    assert 0.003 < np.abs(nac - nac[0]).max() < 0.05
    d0 = np.linalg.norm(nac[0, :, None] - nac[0, None], axis=2)
    dt = np.linalg.norm(nac[:, :, None] - nac[:, None], axis=3)
    np.testing.assert_allclose(dt, np.broadcast_to(d0, dt.shape), atol=1e-12)
    # prescribed tower harmonics: the fore-aft amplitude at 0.85 Hz
    t = truth.time
    fa = truth.tower[:, 1]  # the rotor faces −Y: fore-aft is along Y
    amp = 2 * abs(np.mean(fa * np.exp(-2j * np.pi * 0.85 * t)))
    assert abs(amp - 0.010) < 0.002


def test_three_blades():
    m = RotorModel(blades=paper_blades(3), diameter=12.0)
    tr = simulate(m, 50)
    assert tr.flap_deg.shape == (50, 3)
    np.testing.assert_allclose([b.offset_deg for b in m.blades], [0, 120, 240])


def test_markers_image_at_2_to_4_px():
    m = RotorModel()
    cams = rotor_cameras(m)
    tr = simulate(m, 100)
    X = tr.markers[:, 4:].reshape(-1, 3)  # the rotor's markers
    for cam in cams:
        dist = np.linalg.norm(X - cam.center, axis=1)
        r_px = cam.K[0, 0] * m.marker_radius / dist
        assert 2.0 <= r_px.min() and r_px.max() <= 4.0
        assert 30.0 <= np.linalg.norm(cam.center - np.asarray(m.hub)) <= 60.0
    spread = np.ptp([np.degrees(np.arctan2(c.center[0], -c.center[1])) for c in cams])
    assert spread > 90  # long baselines
    obs = observe_markers(cams, tr, sigma_px=0.0)
    assert len(obs) > 0.95 * tr.markers.size / 3 * len(cams)  # all in view, few merged
    rod = rod_recording(m, 50)
    np.testing.assert_allclose(np.linalg.norm(rod[:, 2] - rod[:, 0], axis=1), 4.0)


def test_validation():
    with pytest.raises(InputError, match="2 or 3 blades"):
        paper_blades(4)
    with pytest.raises(InputError, match="code radii"):
        RotorModel(blades=(BladeSpec(code=0.4), BladeSpec(180.0, code=0.42)))
    with pytest.raises(InputError, match="stations"):
        RotorModel(stations=(0.5, 0.3))
    with pytest.raises(InputError, match="positive"):
        RotorModel(diameter=-1.0)
    with pytest.raises(InputError, match="n_frames"):
        simulate(RotorModel(), 0)


def test_scene_object_and_file():
    from types import SimpleNamespace

    from core.rotor.scene import (
        ROTOR_KEYS,
        model_from_params,
        read_rotor_scene,
        rotor_object_motion,
    )

    m, rate, start, params = read_rotor_scene("assets/scenes/rotor.toml")
    assert rate == 50.0 and start == 0 and params["frames"] == 100
    assert m == RotorModel()  # the asset is the default rotor
    obj = SimpleNamespace(params={"frames": 20, "blades": 3, "yaw": 10.0}, frames=20,
                          radius=0.04)
    X, names, parts = rotor_object_motion(SimpleNamespace(rate=25.0), obj)
    tr = simulate(model_from_params(obj.params, 0.04), 20, rate=25.0)
    np.testing.assert_array_equal(X, tr.markers)
    assert names == tr.names and set(parts) == {"tower", "nacelle", "blade1", "blade2", "blade3"}
    # every marker lies in front of (upwind of) its blade's board: nothing hides it
    for b in range(3):
        (shape, size), T = parts[f"blade{b + 1}"]
        assert shape == "box"
        idx = [i for i, n in enumerate(names) if n.startswith(f"blade{b + 1}_")]
        local = np.einsum("fji,fmj->fmi", T[:, :3, :3], X[:, idx] - T[:, None, :3, 3])
        assert np.all(local[..., 2] - 0.04 > size[2] / 2)  # z: the board's normal, upwind
        assert np.all(np.abs(local[..., 0]) < size[0] / 2)
    for _, T in parts.values():
        np.testing.assert_allclose(np.linalg.det(T[:, :3, :3]), 1.0)
    assert set(ROTOR_KEYS) >= {"frames", "diameter", "blades", "rotation_hz"}
    with pytest.raises(FileFormatError, match="unknown key"):
        model_from_params({"diameterr": 3.0}, 0.05)
