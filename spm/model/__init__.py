"""The model: the pydantic models of a workflow, and their errors turned into located diagnostics."""
