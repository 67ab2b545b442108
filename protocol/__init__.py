"""Contracts between processes: the scenario format, Zenoh keys and payloads, MAVLink helpers.

Pure: no sockets, no clocks, no threads. Both `companion` and `sitl_sim` import it;
it imports neither.
"""
