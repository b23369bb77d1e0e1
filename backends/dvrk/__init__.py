"""The dVRK backend: the da Vinci Research Kit's arms over ROS, with the CRTK conventions.

Modules, one job each:

- :mod:`.options`: ``setup.backends.dvrk`` (namespaces, dVRK version, watchdog, timeouts, cameras);
- :mod:`.link`: the transport-neutral interface (a ROS 1 transport is in :mod:`.ros1`; a ROS 2 one
  would implement the same :class:`~spm_builtins.backends.dvrk.link.Transport`);
- :mod:`.feed`: thread-safe stores of what an arm or a camera last published;
- :mod:`.arm`, :mod:`.motion`: the CRTK arm (busy protocol, watchdog, fault latch, interpolation);
- :mod:`.pacing`: loops at a fixed wall-clock rate (the servo stream, the simulator);
- :mod:`.camera`: stereo from ROS image topics or from OpenCV devices;
- :mod:`.backend`, :mod:`.plugin`: the backend and its plugin (``dvrk`` and ``spm dvrk-sim``);
- :mod:`.sim`: the simulated PSM node served by ``spm dvrk-sim``.

Nothing here imports ROS at module import time except :mod:`.ros1` (imported lazily).
"""
