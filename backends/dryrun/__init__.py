"""The dry-run backend: kinematic PSM-like arms in simulated time, a rendered stereo camera, and
fault injection. Faster than real time; no robot, no physics."""
