"""An example spm-automation plugin, distributed separately from spm.

It registers, through the ``spm`` entry-point group (see ``pyproject.toml``):

* the subtask ``palpation``: press the tool tip into tissue at a point, hold, lift off, retreat;
* the primitive ``circle``: move the tip around a circle in the base-frame xy-plane;
* the perception component ``image_stats``: mean intensity and texture of the left image.

The hooks live in :mod:`spm_example_plugin.plugin`.
"""

__version__ = "0.1.0"
