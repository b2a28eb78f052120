"""Rotor analysis against the model's truth: exact on exact markers; through simulated cameras
(0.04 px centre noise) calibrated with a rod carried through the rotor disk, the issue's
targets over 20 rotations; bad input gives gaps or clear errors."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from core.errors import CalibrationError, InputError, ReconstructionError
from core.rotor.analysis import analyze_rotor, layout_from_model, wrap_deg
from core.rotor.cameras import calibrate_rotor_cameras, reconstruct_observations
from core.rotor.model import RotorModel, paper_blades, simulate
from core.rotor.spectrum import amplitude_spectrum, blade_phases, harmonic_peaks
from core.synth.rotor import calibration_accuracy, observe_markers, rod_recording, rotor_cameras

RATE = 50.0
SIGMA = 0.04
N = 1000  # 20 rotations at 1 Hz


def _rms(x, axis=0):
    return np.sqrt(np.nanmean(np.asarray(x) ** 2, axis=axis))


def _check_exact(tr, res):
    np.testing.assert_allclose(res.flap_deg, tr.flap_deg, atol=1e-9)
    np.testing.assert_allclose(res.torsion_deg, tr.torsion_deg, atol=1e-9)
    np.testing.assert_allclose(res.chord_deg, tr.chord_deg, atol=1e-9)
    lag = tr.lead_lag_deg - np.mean(tr.lead_lag_deg, axis=0)
    np.testing.assert_allclose(res.lead_lag_deg, lag, atol=1e-3)


def test_exact_markers_give_exact_angles():
    m = RotorModel()
    tr = simulate(m, 300, rate=RATE)
    rng = np.random.default_rng(0)
    frames = [rng.permutation(x) for x in tr.markers]  # unlabelled, any order
    res = analyze_rotor(frames, RATE, layout_from_model(m))
    _check_exact(tr, res)
    assert res.notes == []
    np.testing.assert_allclose(res.rotation_hz, 1.0, rtol=1e-9)
    np.testing.assert_allclose(res.blade_offset_deg, [0.0, 180.0], atol=0.05)
    assert np.max(np.abs(wrap_deg(res.azimuth_deg - tr.azimuth_deg))) < 0.05
    cosang = np.clip(np.sum(res.axis * tr.axis, axis=1), -1, 1)
    assert np.degrees(np.arccos(cosang)).max() < 1e-4
    np.testing.assert_allclose(res.centre, tr.centre, atol=1e-9)
    # tower motion: the nacelle markers' centroid about its mean
    nac = tr.markers[:, tr.kind == "nacelle"].mean(axis=1)
    np.testing.assert_allclose(res.nacelle_displacement, nac - nac.mean(0), atol=1e-9)
    assert np.abs(res.nacelle_displacement).max() > 0.005


def test_biased_nacelle_marker_is_dropped():
    """A nacelle marker partly hidden (its centre biased by 8 mm in 30 % of the frames, the
    first among them) is left out of those frames' nacelle fits and of the reference
    shape: the angles stay exact, not tilted with the marker's bias."""
    from core.rotor.analysis import nacelle_poses

    m = RotorModel()
    tr = simulate(m, 200, rate=RATE)
    X = tr.markers.copy()
    k = np.flatnonzero(tr.kind == "nacelle")[1]
    X[:60, k] += [0.0, 0.0, 0.008]
    res = analyze_rotor(list(X), RATE, layout_from_model(m))
    np.testing.assert_allclose(res.flap_deg, tr.flap_deg, atol=1e-9)
    assert res.notes == []
    static = [np.isin(np.arange(X.shape[1]), np.flatnonzero(tr.kind == "nacelle"))] * len(X)
    R, _, ok, _ = nacelle_poses(list(X), static, fit_tol=1.0)  # nothing dropped: tilted
    assert ok.all()
    tilt = [np.degrees(np.arccos(np.clip((np.trace(R[f].T @ tr.nacelle_R[f] @ tr.nacelle_R[0].T)
                                          - 1) / 2, -1, 1))) for f in range(60, 200)]
    assert min(tilt) > 0.05
    # three markers only, one of them biased in frames 20-79: no consistent fit there, the
    # pose is interpolated and said to be
    X = tr.markers.copy()
    X[20:80, k] += [0.0, 0.0, 0.008]
    three = [x[np.arange(len(x)) != np.flatnonzero(tr.kind == "nacelle")[0]] for x in X]
    res3 = analyze_rotor(three, RATE, layout_from_model(m))
    assert any("nacelle pose not measured in 60 frames" in n for n in res3.notes), res3.notes
    err = np.abs(res3.flap_deg - tr.flap_deg)
    # the tower's slope is not followed through the gap (and the axis fitted over every
    # frame takes some of that): marked, and off by less than the slope itself
    assert err[np.r_[0:20, 80:200]].max() < 0.02 and err[20:80].max() < 0.1


def test_three_blades_yawed_and_tilted():
    m = RotorModel(blades=paper_blades(3), yaw_deg=30.0, tilt_deg=6.0, rate_hz=1.4,
                   azimuth0_deg=77.0)
    tr = simulate(m, 200, rate=RATE)
    res = analyze_rotor(list(tr.markers), RATE, layout_from_model(m))
    _check_exact(tr, res)
    np.testing.assert_allclose(res.blade_offset_deg, [0.0, 120.0, 240.0], atol=0.05)


def test_rotor_turning_the_other_way():
    """The mirror image of a rotor turns the other way; every angle stays the same."""
    m = RotorModel()
    tr = simulate(m, 200, rate=RATE)
    res = analyze_rotor(list(tr.markers * [-1.0, 1.0, 1.0]), RATE, layout_from_model(m))
    _check_exact(tr, res)
    assert res.rotation_hz > 0
    assert np.max(np.abs(wrap_deg(res.azimuth_deg - tr.azimuth_deg))) < 0.05


@pytest.fixture(scope="module")
def setup():
    m = RotorModel()
    cams = rotor_cameras(m)
    rod = observe_markers(cams, rod_recording(m, 600, seed=1), sigma_px=SIGMA, seed=2)
    cal, _ = calibrate_rotor_cameras(list(cams), rod.frame, rod.camera, rod.xy,
                                     surveyed=cams[0])
    tr = simulate(m, N, rate=RATE)
    obs = observe_markers(cams, tr, sigma_px=SIGMA, seed=3)
    pts = reconstruct_observations(cal, obs.frame, obs.camera, obs.xy, n_frames=N)
    return dict(model=m, cams=cams, cal=cal, truth=tr, obs=obs, points=[p.xyz for p in pts])


def test_calibration_and_marker_accuracy(setup):
    acc = calibration_accuracy(setup["cal"], setup["cams"], setup["model"])
    print("rotor calibration:", acc, "metadata 1 :", setup["cal"].metadata["one_in"])
    assert acc["point_one_in"] > 20_000 and acc["diameter_one_in"] > 20_000
    tr = setup["truth"]
    err = np.concatenate([cKDTree(tr.markers[f]).query(p)[0]
                          for f, p in enumerate(setup["points"])])
    print(f"marker RMS {_rms(err) * 1e3:.3f} mm over {len(err)} markers")
    assert len(err) > 0.97 * tr.markers.shape[0] * tr.markers.shape[1]
    assert _rms(err) <= 1.5e-3 and err.max() < 0.01


@pytest.fixture(scope="module")
def result(setup):
    return analyze_rotor(setup["points"], RATE, layout_from_model(setup["model"]),
                         calibrated_volume=setup["cal"].metadata["calibrated_volume"])


def test_flap_lead_lag_torsion_accuracy(setup, result):
    tr = setup["truth"]
    flap = _rms(result.flap_deg - tr.flap_deg)
    print("flap RMS error per blade (deg):", flap)
    assert np.all(flap <= 0.05)
    assert np.isfinite(result.flap_deg).mean() > 0.99
    lag = _rms(result.lead_lag_deg - (tr.lead_lag_deg - tr.lead_lag_deg.mean(0)))
    tors = _rms(result.torsion_deg - tr.torsion_deg)
    print("lead-lag, torsion RMS error (deg):", lag, tors)
    assert np.all(lag < 0.1) and np.all(tors < 0.4)
    assert np.max(np.abs(wrap_deg(result.azimuth_deg - tr.azimuth_deg))) < 0.3


def test_spectral_peaks_and_phase(setup, result):
    m = setup["model"]
    assert abs(result.rotation_hz - m.rate_hz) < 1e-3
    peaks = [harmonic_peaks(result.flap_deg[:, b], RATE, result.rotation_hz, orders=(1, 2, 3))
             for b in range(m.n_blades)]
    for b, spec in enumerate(m.blades):
        for (k, amp, _), p in zip(spec.flap, peaks[b], strict=True):
            print(f"blade {b + 1} {k}P: {p.frequency:.4f} Hz, {p.amplitude:.4f} deg "
                  f"(prescribed {k * m.rate_hz} Hz, {amp} deg)")
            assert p.order == k
            assert abs(p.frequency / (k * m.rate_hz) - 1) < 0.01
            assert abs(p.amplitude / amp - 1) < 0.05
    # the blades' phase shift: k × 180° with the same prescribed phases
    shift = blade_phases(peaks)[1]
    print("phase of blade 2 vs blade 1 at 1P, 2P, 3P:", shift)
    assert abs(abs(shift[0]) - 180) < 3 and abs(shift[1]) < 5 and abs(abs(shift[2]) - 180) < 5
    # the spectrum shows the 1P peak at its amplitude, the two blades' heights differ
    f, a = amplitude_spectrum(result.flap_deg[:, 1], RATE)
    j = np.argmin(np.abs(f - m.rate_hz))
    assert abs(a[j] / 0.45 - 1) < 0.05 and a[j] > 1.3 * peaks[0][0].amplitude


def test_spectrum_of_a_series_with_gaps():
    rng = np.random.default_rng(3)
    t = np.arange(2000) / RATE
    x = 0.7 + 0.3 * np.cos(2 * np.pi * 1.3 * t + 0.5) + 0.1 * np.cos(2 * np.pi * 2.6 * t - 1.0)
    x = x + rng.normal(0, 0.01, len(t))
    x[rng.random(len(t)) < 0.3] = np.nan  # 30 % gaps
    x[500:800] = np.nan  # and a long one
    p1, p2 = harmonic_peaks(x, RATE, 1.3, orders=(1, 2))
    assert abs(p1.frequency / 1.3 - 1) < 1e-3 and abs(p2.frequency / 2.6 - 1) < 1e-3
    assert abs(p1.amplitude / 0.3 - 1) < 0.01 and abs(p2.amplitude / 0.1 - 1) < 0.02
    assert abs(p1.phase_deg - np.degrees(0.5)) < 1 and abs(p2.phase_deg + np.degrees(1.0)) < 2
    with pytest.raises(InputError, match=r"spans 1\.\d\d rotations; the harmonics need at least 2"):
        harmonic_peaks(x[:int(1.5 / 1.3 * RATE) + 1], RATE, 1.3)


def _drop_near(points, truth, marker, frames, radius=0.05):
    out = list(points)
    for f in frames:
        d = np.linalg.norm(out[f] - truth.markers[f, marker], axis=1)
        out[f] = out[f][d > radius]
    return out


def test_lost_blade_marker_is_a_gap(setup):
    tr = setup["truth"]
    tip = tr.names.index("blade2_s3le")
    code1 = tr.names.index("blade1_code")
    lost = range(300, 700)  # 8 revolutions
    pts = _drop_near(setup["points"], tr, tip, lost)
    pts = _drop_near(pts, tr, code1, range(100, 600))
    res = analyze_rotor(pts, RATE, layout_from_model(setup["model"]))
    assert np.all(np.isnan(res.torsion_deg[list(lost), 1]))
    assert np.isfinite(res.torsion_deg[list(lost), 0]).mean() > 0.99
    assert np.isfinite(res.flap_deg).mean() > 0.99  # flap still measured, from the rest
    assert np.all(_rms(res.flap_deg - tr.flap_deg) <= 0.05)
    assert any("blade 2: no torsion in" in n for n in res.notes)


def test_hub_lost_for_a_while(setup):
    tr = setup["truth"]
    hub = [tr.names.index(f"hub{k}") for k in range(4)]
    pts = list(setup["points"])
    for k in hub:
        pts = _drop_near(pts, tr, k, range(400, 480))
    res = analyze_rotor(pts, RATE, layout_from_model(setup["model"]))
    assert np.all(np.isnan(res.lead_lag_deg[400:480]))
    assert any("without the hub ring" in n for n in res.notes)
    ok = np.isfinite(res.azimuth_deg)
    assert ok[480:].all()
    assert np.max(np.abs(wrap_deg(res.azimuth_deg[ok] - tr.azimuth_deg[ok]))) < 0.3
    assert np.all(_rms(res.flap_deg - tr.flap_deg) <= 0.05)


def test_ghost_points_do_not_change_the_angles(setup):
    tr = setup["truth"]
    rng = np.random.default_rng(5)
    m = setup["model"]
    a, u, v = m.plane_basis()
    pts = []
    for p in setup["points"]:
        r, ang = rng.uniform(0.5, 5, 6), rng.uniform(0, 2 * np.pi, 6)
        g = np.asarray(m.hub) + (r * np.cos(ang))[:, None] * u + (r * np.sin(ang))[:, None] * v
        ring = rng.uniform(0, 2 * np.pi)  # and one in the hub ring's band
        h = np.asarray(m.hub) + m.hub_radius * (np.cos(ring) * u + np.sin(ring) * v)
        pts.append(np.vstack([p, g + rng.normal(0, 0.05, (6, 3)), h]))
    res = analyze_rotor(pts, RATE, layout_from_model(m))
    assert np.all(_rms(res.flap_deg - tr.flap_deg) <= 0.05)
    assert np.isfinite(res.flap_deg).mean() > 0.95
    lag = _rms(res.lead_lag_deg - (tr.lead_lag_deg - tr.lead_lag_deg.mean(0)))
    assert np.all(lag < 0.1) and np.isfinite(res.lead_lag_deg).mean() > 0.9


def test_camera_seeing_only_one_blade(setup):
    tr, obs, cams = setup["truth"], setup["obs"], setup["cams"]
    blade2 = np.flatnonzero(tr.blade == 1)
    only_one = (obs.camera == 0) & np.isin(obs.marker, blade2)
    # with 4 cameras the other three still measure blade 2
    sub = obs.subset(~only_one)
    n = 300
    pts = reconstruct_observations(cams, sub.frame, sub.camera, sub.xy, n_frames=n)
    res = analyze_rotor([p.xyz for p in pts], RATE, layout_from_model(setup["model"]))
    assert np.all(_rms(res.flap_deg - tr.flap_deg[:n]) <= 0.05)
    # with two cameras, one of them blind to blade 2: blade 2 is a gap, blade 1 measured
    two = sub.subset(np.isin(sub.camera, [0, 2]))
    cam2 = two.camera.copy()
    cam2[cam2 == 2] = 1
    pts = reconstruct_observations([cams[0], cams[2]], two.frame, cam2, two.xy, n_frames=n)
    res = analyze_rotor([p.xyz for p in pts], RATE, layout_from_model(setup["model"]))
    assert np.all(np.isnan(res.flap_deg[:, 1]))
    assert any("blade(s) [2] not seen" in x for x in res.notes)
    assert np.isfinite(res.flap_deg[:, 0]).mean() > 0.8  # two-ray points only where unambiguous
    assert _rms(res.flap_deg[:, 0] - tr.flap_deg[:n, 0]) < 0.1


def test_calibration_not_covering_the_rotor_disk(setup):
    m, cams = setup["model"], setup["cams"]
    rod = observe_markers(cams, rod_recording(m, 300, cover=0.3, seed=4), sigma_px=SIGMA,
                          seed=5)
    cal, _ = calibrate_rotor_cameras(list(cams), rod.frame, rod.camera, rod.xy,
                                     surveyed=cams[0])
    with pytest.raises(CalibrationError, match="outside the calibrated volume.*whole rotor disk"):
        analyze_rotor(setup["points"][:100], RATE, layout_from_model(m),
                      calibrated_volume=cal.metadata["calibrated_volume"])


def test_errors(setup):
    tr = setup["truth"]
    lay = layout_from_model(setup["model"])
    with pytest.raises(InputError, match="at least 3 frames"):
        analyze_rotor(setup["points"][:2], RATE, lay)
    no_hub = [np.delete(x, range(4, 8), axis=0) for x in tr.markers[:100]]
    with pytest.raises(ReconstructionError, match="hub ring was seen"):
        analyze_rotor(no_hub, RATE, lay)
    with pytest.raises(ReconstructionError, match="moving markers"):
        analyze_rotor([x[:4] for x in tr.markers[:100]], RATE, lay)
    with pytest.raises(InputError, match="rate"):
        analyze_rotor(setup["points"][:10], 0.0, lay)
