"""``spm dvrk-sim``: simulated PSMs (and optionally a workflow's world) served on the dVRK's ROS topics.

- :mod:`.psm`: one kinematic PSM with the dVRK's state semantics (no ROS);
- :mod:`.faults`: the fault injection specs (``--fault``, the ``/dvrk_sim/inject`` topic);
- :mod:`.world`: the workflow's scene: phantom, rendered stereo cameras, dissection by the jaws;
- :mod:`.node`: the ROS 1 node (topics, ``/clock``, parameters); its ROS 2 twin is
  :mod:`spm_builtins.backends.dvrk.ros2.sim_node` (``spm dvrk-sim --ros 2``);
- :mod:`.command`: the command-line command.
"""
