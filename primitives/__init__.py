"""Built-in motion primitives: move_to, move_relative, penetrate, pull_out, open_jaw, close_jaw,
grasp, release, retreat, hold. Registered by :mod:`spm_builtins.primitives.plugin`."""
