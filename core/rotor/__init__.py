"""Wind-turbine rotor motion (paper sections 4.3 and 6).

- :mod:`.model` — the rotor (tower, nacelle, hub ring, 2–3 blades with chord pairs and code
  markers; flap, lead-lag, torsion and tower motion) and its exact ground truth;
- :mod:`.cameras` — 4 cameras 30–60 m away, projection with centre noise, a calibration rod
  carried through the rotor disk, stick calibration and its accuracy over the disk,
  reconstruction of every frame;
- :mod:`.analysis` — rotor axis, azimuth, blade identity, flap, lead-lag and torsion from
  unlabelled 3-D markers, gaps marked (the nacelle's pose per frame: :mod:`.nacelle`);
- :mod:`.spectrum` — spectra over many rotations with the 1P, 2P… peaks and blade phases;
- :mod:`.report` — angles.csv, peaks, report.md and the plots of the paper's figs. 8 and 9;
- :mod:`.scene` — the rotor as an object of a synthetic capture scene (``primas render``).
"""
