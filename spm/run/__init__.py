"""Running: the engine that executes a validated plan on a backend, and the run record it writes."""
