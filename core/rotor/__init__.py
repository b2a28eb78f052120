"""Wind-turbine rotor motion (paper sections 4.3 and 6): the rotor model with its ground
truth (:mod:`.model`), the camera set-up and projection (:mod:`.cameras`) and the analysis of
measured markers into rotor axis, azimuth and blade angles (:mod:`.analysis`)."""
