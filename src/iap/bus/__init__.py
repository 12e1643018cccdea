"""Swarmlink: the CAN fieldbus between the platform's computer and its sub-UAVs.

The paper's platform sends each sub-UAV its attitude and thrust setpoint over a CAN
bus with a one-to-many protocol it calls Swarmlink (Shi & Yu 2022, section 4.3). This
package is that layer, specified in ``docs/swarmlink.md``:

- ``swarmlink.dbc`` / ``swarmlink_fd.dbc``: the message set (classic CAN / CAN FD);
- :mod:`dbc`: what the code reads from them (IDs, senders, broadcast, value tables as
  enums), both files checked against each other on load;
- :mod:`codec`: encoding and decoding with cantools, ID map and addressing;
- :mod:`timing`: bit-exact frame lengths (CRC, bit stuffing, bit-rate switch);
- :mod:`medium`: a discrete-event CAN bus (arbitration, error frames, fault
  confinement) behind a python-can bus interface;
- :mod:`secoc`: per-frame MAC and freshness counter (AUTOSAR SecOC style);
- :mod:`faults`: frame loss, bursts, corruption, silent nodes, bus-off;
- :mod:`node`: what both nodes share (python-can framing, reception, dispatch by
  message name); :mod:`master` and :mod:`slave`: the two nodes;
- :mod:`events`: the nodes' typed events and their rendering as text;
- :mod:`link`: the bus in the simulation loop; :mod:`study`: load and latency analysis.
"""
