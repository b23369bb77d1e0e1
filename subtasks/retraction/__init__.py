"""The ``retraction`` subtask: grasp tissue, pull it by a displacement, hold it until released."""
