"""Motor faults: injection in the plant, detection from telemetry, reconfiguration.

- :mod:`iap.faults.injection`: the scenario's ``[[fault]]`` table applied to the
  thrust the sub-UAVs really produce (the plant side; nothing else reads it);
- :mod:`iap.faults.motor_detector`: each sub-UAV's measured thrust against what its
  command gives through the known motor lag, with a threshold, hysteresis and a
  persistence time (the controller side);
- :mod:`iap.faults.reconfigure`: one reaction for every failed sub-UAV, whether the
  motor detector or the bus's failure detector found it: exclusion from the
  allocation and a rebuilt MPC when the rest keep rank(B) = 6 and can hover, else a
  controlled descent.

See docs/faults.md.
"""
