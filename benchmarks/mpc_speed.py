"""MPC speed: gmpc against do-mpc (IPOPT) and a naive acados OCP (same as `iap bench mpc`).

    python benchmarks/mpc_speed.py [--horizons 20,40] [--duration 10]

Prints a table and one JSON line. See src/iap/bench/mpc.py for what is measured.
"""

import sys

from iap.cli.app import main

if __name__ == "__main__":
    sys.exit(main(["bench", "mpc", *sys.argv[1:]]))
