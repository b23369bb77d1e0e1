"""Built-in subtask plugins, one sub-package each."""
