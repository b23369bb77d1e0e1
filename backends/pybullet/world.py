"""The simulated world: one PyBullet physics client, its fixed time step, and the backend clock.

Time is simulated: :meth:`World.step` advances it by one physics step (``1 / physics_hz``), and
everything that waits (moves, dwells, camera captures) waits by stepping the world, so a run is
faster than real time and reproducible. Callbacks registered with :meth:`World.on_step` run after
every step (the tissue's fibre monitor, the grasp monitor); those registered with
:meth:`World.before_step` before it (external forces, which PyBullet clears after each step).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Callable


@contextlib.contextmanager
def quiet_c_output():
    """Silence what PyBullet's C code prints on stdout (its build time, ``argv[0]=``) while it loads
    and connects; Python-level output is untouched once the block ends."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no real stdout (an embedding host): nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _caching_client(bullet_client):
    """PyBullet's ``BulletClient`` builds a new ``functools.partial`` on every attribute access (about
    4 us, a million times a run); this subclass keeps each one after its first use."""

    class CachingClient(bullet_client.BulletClient):
        def __getattr__(self, name):
            attribute = super().__getattr__(name)
            if name != "disconnect":
                self.__dict__[name] = attribute
            return attribute

    return CachingClient


def load_pybullet():
    """Import pybullet, or raise a clear error naming the extra that installs it."""
    try:
        with quiet_c_output():
            import pybullet
            from pybullet_utils import bullet_client
    except ImportError as exc:  # pragma: no cover - depends on the environment
        from spm.backend import BackendError

        raise BackendError("the pybullet backend needs PyBullet: pip install 'spm-automation[pybullet]'") from exc
    return pybullet, bullet_client


class World:
    """A PyBullet client (DIRECT, or GUI when asked and a display exists), no gravity (the arms are
    gravity-compensated, the tissue held by its constraints), lengths in mm."""

    def __init__(self, physics_hz: float = 240.0, gui: bool = False, solver_iterations: int = 20):
        pb, bullet_client = load_pybullet()
        self.pb = pb
        mode = pb.GUI if gui else pb.DIRECT
        with quiet_c_output():
            self.client = _caching_client(bullet_client)(connection_mode=mode)
        self.gui = gui
        self.dt = 1.0 / physics_hz
        self.steps = 0
        c = self.client
        c.setGravity(0, 0, 0)
        c.setTimeStep(self.dt)
        c.setPhysicsEngineParameter(numSolverIterations=solver_iterations, deterministicOverlappingPairs=1)
        self._callbacks: list[Callable[[], None]] = []
        self._before: list[Callable[[], None]] = []
        self._connected = True

    # -- time ------------------------------------------------------------------------------
    def now(self) -> float:
        """Simulated time (s) since the world was made."""
        return self.steps * self.dt

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            for callback in self._before:
                callback()
            self.client.stepSimulation()
            self.steps += 1
            for callback in self._callbacks:
                callback()

    def sleep(self, duration_s: float) -> None:
        """Advance simulated time by ``duration_s`` (rounded up to whole steps)."""
        if duration_s > 0:
            self.step(max(1, math.ceil(duration_s / self.dt - 1e-9)))

    def on_step(self, callback: Callable[[], None]) -> None:
        self._callbacks.append(callback)

    def before_step(self, callback: Callable[[], None]) -> None:
        self._before.append(callback)

    # -- lifetime --------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect (safe to call more than once)."""
        if self._connected:
            self._connected = False
            try:
                self.client.disconnect()
            except Exception:  # noqa: BLE001 - already gone
                pass


class WorldClock:
    """The backend protocol's clock over a :class:`World`."""

    def __init__(self, world: World):
        self.world = world

    def now(self) -> float:
        return self.world.now()

    def sleep(self, duration_s: float) -> None:
        self.world.sleep(duration_s)
