"""The tools of facecast's tests, benchmarks and demo, which neither application runs.

Child processes with their logs (:mod:`~facecast_devtools.processes`), real NATS
brokers on loopback (:mod:`~facecast_devtools.nats_server`), a lossy, jittery
network relay (:mod:`~facecast_devtools.impairment`), the test browser's
command line (:mod:`~facecast_devtools.browser`), files that lie about
themselves (:mod:`~facecast_devtools.hostile_files`) and a tracker's head pose beside a
rigid reference (:mod:`~facecast_devtools.pose_reference`). Nothing under ``protocol``,
``facecast_common``, ``interop``, ``tracker_server`` or ``animation_client``
imports it (tests/test_architecture.py checks).
"""
