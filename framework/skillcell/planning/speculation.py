"""The next skill's joint reference computed while a skill moves (speculative planning): from the
state its effect model predicts, with the arm where its reference ends, the planner's next
choice and that skill's reference are worked out as the motion starts. After the motion the
loop decides from the observed state as always; where it chose the same skill with free values
within ``FREE_TOL`` and the cell is where the guess had it (:func:`agrees`), the guessed
reference is executed at once instead of being retrieved and solved again.

On a cell in real time the guess is worked out in a thread beside the motion (``concurrent``).
In a lock-step run the motion costs no cell time while the guess is worked out, and a thread
would only compete with the physics loop: the guess is worked out at the motion's start,
outside the decision's latency, its time kept (:attr:`Speculator.seconds`) to be set against
the motion's duration, which a cell in real time has for it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from skillcell.execution.motion import JointReference
from skillcell.models.frames import pose_error
from skillcell.placement import wrap
from skillcell.state import CellState

AGREE = (0.2, 2.0)     # cm, degrees: the hand and each object the next skill involves, from the
                       # guess
JOINTS_TOL = 0.01      # rad: each joint from the guess
GAP_TOL = 0.01         # m: the commanded finger gap from the guess (a driver may keep it 5 mm
                       # inside its limits)
FREE_TOL = (0.002, np.radians(2.0))   # m for a point, rad for a yaw: a free value from the guess


@dataclass(frozen=True)
class Guess:
    """What was worked out during a skill's motion: the ``state`` predicted after it, the skill
    the planner would choose there and its free values, and that skill's joint reference from
    there (None where there was nothing to choose or reach)."""

    state: CellState
    skill: str | None = None
    free: Mapping[str, np.ndarray] | None = None
    reference: JointReference | None = None


class Speculator:
    """One guess at a time, in a thread if ``concurrent``, else at once: :meth:`start` as a
    skill's motion starts, :meth:`wait` before the next decision, :meth:`take` the reference
    where it agrees."""

    def __init__(self, concurrent: bool = False) -> None:
        self.concurrent = concurrent
        self._thread: threading.Thread | None = None
        self._guess: Guess | None = None
        self.error: Exception | None = None   # what the last guess raised, if anything
        self.seconds = 0.0                    # wall time the last guess took

    def start(self, guess: Callable[[], Guess]) -> None:
        """Work out ``guess()`` in place of the one before (which is waited for first)."""
        self.wait()
        self._guess, self.error = None, None

        def work() -> None:
            t0 = time.perf_counter()
            try:
                self._guess = guess()
            except Exception as e:   # a guess that fails is no guess; said in error
                self.error = e
            self.seconds = time.perf_counter() - t0
        if not self.concurrent:
            work()
            return
        self._thread = threading.Thread(target=work, name="speculation", daemon=True)
        self._thread.start()

    def wait(self) -> None:
        """Until the guess under way, if any, is worked out."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def take(self, skill: str, free: Mapping[str, np.ndarray], state: CellState,
             objects: Iterable[str]) -> JointReference | None:
        """The guessed reference if the guess was ``skill`` with ``free`` and the observed
        ``state`` agrees with the guessed one on the hand and ``objects`` (:func:`agrees`);
        else None. Either way the guess is used up."""
        self.wait()
        guess, self._guess = self._guess, None
        if guess is None or guess.reference is None or guess.skill != skill:
            return None
        if not (same_free(free, guess.free or {}) and agrees(state, guess.state, objects)):
            return None
        return guess.reference


def same_free(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> bool:
    """Whether free values ``a`` and ``b`` name the same parameters, each within ``FREE_TOL``
    (a point (3,) m, a yaw (1,) rad)."""
    if set(a) != set(b):
        return False
    for name, value in a.items():
        x, y = np.asarray(value, float), np.asarray(b[name], float)
        if x.shape != y.shape:
            return False
        if x.size == 1:
            if abs(wrap(float(x[0] - y[0]))) > FREE_TOL[1]:
                return False
        elif np.linalg.norm(x - y) > FREE_TOL[0]:
            return False
    return True


def agrees(observed: CellState, guessed: CellState, objects: Iterable[str]) -> bool:
    """Whether the cell is where the guess had it: the same grasp, the joints within
    ``JOINTS_TOL``, the finger gap within ``GAP_TOL``, the hand and each of ``objects`` within
    ``AGREE``."""
    if observed.grasped != guessed.grasped:
        return False
    if np.abs(observed.joints - guessed.joints).max() > JOINTS_TOL:
        return False
    if abs(observed.gripper_command - guessed.gripper_command) > GAP_TOL:
        return False
    pairs = [(observed.ee, guessed.ee), *((observed.objects[o], guessed.objects[o])
                                          for o in objects)]
    return all(cm <= AGREE[0] and deg <= AGREE[1]
               for cm, deg in (pose_error(a, b) for a, b in pairs))
