"""Hardening tests: bounded behaviour under failures and hostile input.

MAVLink side: failsafes, MAVLink 2 signing, MAVLink fuzzing, overload and restarts
(test_failsafe, test_signing, test_mavlink_fuzz, test_overload, test_restart; helpers
in support.py and mavlink_fuzz_frames.py). Zenoh side: Zenoh payload fuzzing and the
other Zenoh-input checks (test_zenoh_fuzz; helpers in fuzz_inputs.py, processes.py and
rig.py). Tests about processes or links run the real console scripts over loopback;
docs/SAFETY.md lists the promises these tests check and the figures they measured.
"""
