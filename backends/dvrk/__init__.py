"""The dVRK backend: the da Vinci Research Kit's arms over ROS, with the CRTK conventions.

Modules, one job each:

- :mod:`.options`: ``setup.backends.dvrk`` (namespaces, dVRK version, watchdog, timeouts, cameras);
- :mod:`.link`: the transport-neutral interface, implemented for ROS 1 in :mod:`.ros1` (rospy) and
  for ROS 2 in :mod:`.ros2` (rclpy; ``setup.backends.dvrk.ros`` or ``$ROS_VERSION`` chooses);
- :mod:`.feed`: thread-safe stores of what an arm or a camera last published;
- :mod:`.arm`, :mod:`.motion`: the CRTK arm (busy protocol, watchdog, fault latch, interpolation);
- :mod:`.pacing`: loops at a fixed wall-clock rate (the servo stream, the simulator);
- :mod:`.camera`: stereo from ROS image topics or from OpenCV devices;
- :mod:`.backend`, :mod:`.plugin`: the backend and its plugin (``dvrk`` and ``spm dvrk-sim``);
- :mod:`.sim`: the simulated PSM node served by ``spm dvrk-sim``.

Nothing here imports ROS at module import time except :mod:`.ros1` and :mod:`.ros2` (imported
lazily; one process uses one of them: :mod:`.ros2.env`).
"""
