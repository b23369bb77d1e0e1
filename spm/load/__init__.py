"""Loading: YAML with the file, line and column of every node, and ``use:`` composition across files."""
