"""The ``spm`` command line: validate, plugins, describe, run."""
