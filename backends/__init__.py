"""Execution backends, one sub-package each (dry run here; PyBullet and the dVRK in their own)."""
