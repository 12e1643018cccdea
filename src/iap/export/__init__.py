"""`iap export-solver`: the MPC's generated C solvers with a C driver that replays a
recorded closed loop (docs/export-solver.md)."""
