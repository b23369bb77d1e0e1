"""The ``sequence`` subtask: primitives composed in YAML, executed in order."""
