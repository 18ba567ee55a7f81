"""CMA-ES through pycma, behind the ask/tell :class:`~optim.base.Optimizer` interface."""

from __future__ import annotations

import contextlib
import io
import pickle
from collections.abc import Iterator
from typing import Any

import numpy as np

from optim.base import Optimizer


@contextlib.contextmanager
def _private_global_rng(holder: CMAES) -> Iterator[None]:
    """Run pycma on the optimizer's own copy of numpy's *global* random state.

    pycma draws from ``np.random`` (the legacy global generator). Swapping in a private
    state keeps runs reproducible regardless of what else uses ``np.random``, lets the state
    round-trip through ``state_dict()``, and leaves the caller's global state untouched.
    """
    outer = np.random.get_state()
    if holder._np_state is not None:
        np.random.set_state(holder._np_state)
    try:
        yield
    finally:
        holder._np_state = np.random.get_state()
        np.random.set_state(outer)


_GLOBAL = "numpy.random.global"


class _Pickler(pickle.Pickler):
    """Pickles references to numpy's global generator by name, not by value.

    pycma keeps ``np.random.randn`` (a bound method of the global ``RandomState``) in its
    options and samplers; a plain pickle would copy that generator, so an unpickled
    strategy would draw from a detached copy instead of the state this module swaps in.
    """

    def persistent_id(self, obj: Any) -> Any:
        rand = np.random.mtrand._rand
        if obj is rand:
            return (_GLOBAL, None)
        if callable(obj) and getattr(obj, "__self__", None) is rand:
            return (_GLOBAL, obj.__name__)
        return None


class _Unpickler(pickle.Unpickler):
    def persistent_load(self, pid: Any) -> Any:
        tag, attr = pid
        if tag != _GLOBAL:
            raise pickle.UnpicklingError(f"unknown persistent id {pid!r}")
        rand = np.random.mtrand._rand
        return rand if attr is None else getattr(rand, attr)


def _dumps(obj: Any) -> bytes:
    buf = io.BytesIO()
    _Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buf.getvalue()


def _loads(data: bytes) -> Any:
    return _Unpickler(io.BytesIO(data)).load()


class CMAES(Optimizer):
    """CMA-ES (pycma) maximising the reward over ``[-1, 1]^dim``.

    pycma minimises ``-reward``, starting at the origin with step ``sigma0`` and box bounds
    ``[-1, 1]``. Non-finite rewards (NaN / ``-inf``) are given a fitness worse than every
    finite one of their generation. ``ask()`` is idempotent until the next ``tell()``.

    Args:
        dim: Number of genes (pycma needs at least 2 for a meaningful run; 1 works).
        popsize: Candidates per generation.
        seed: Seed; pycma gets ``seed + 1`` (its seed 0 means "from the clock").
        key_indices: Accepted for a uniform interface; ignored (keys are searched as
            continuous genes).
        sigma0: Initial step size.

    Raises:
        ValueError: On invalid sizes or ``sigma0 <= 0``.
    """

    def __init__(
        self,
        dim: int,
        popsize: int,
        seed: int = 0,
        key_indices=None,
        *,
        sigma0: float = 0.3,
    ):
        super().__init__(dim, popsize, seed=seed, key_indices=key_indices)
        if not sigma0 > 0.0:
            raise ValueError(f"sigma0 must be > 0, got {sigma0!r}")
        self.sigma0 = float(sigma0)
        self._np_state: tuple | None = None
        self._asked: np.ndarray | None = None  # pycma's solutions of the pending ask
        opts = {
            "popsize": self.popsize,
            "bounds": [-1.0, 1.0],
            "seed": self.seed + 1,
            "verbose": -9,
        }
        import cma  # here, not at the top: importing pycma takes a second

        outer = np.random.get_state()
        try:
            self.es = cma.CMAEvolutionStrategy(np.zeros(self.dim), self.sigma0, opts)
            self._np_state = np.random.get_state()  # as seeded by pycma
        finally:
            np.random.set_state(outer)

    def ask(self) -> np.ndarray:
        """The next population pycma samples, clipped to ``[-1, 1]``."""
        if self._asked is None:
            with _private_global_rng(self):
                self._asked = np.asarray(self.es.ask(), dtype=np.float64)
        return np.clip(self._asked, -1.0, 1.0)

    @staticmethod
    def fitness(rewards: np.ndarray) -> np.ndarray:
        """The pycma fitness (to minimise) of told rewards; non-finite ones made finite.

        Args:
            rewards: ``(n,)`` rewards (``-inf`` for failures, NaN allowed).

        Returns:
            ``(n,)`` finite fitness: ``-reward``, with ``-inf``/NaN rewards worse than the
            worst finite one and ``+inf`` rewards better than the best.
        """
        f = -np.asarray(rewards, dtype=np.float64)
        f = np.where(np.isnan(f), np.inf, f)
        finite = np.isfinite(f)
        if not finite.any():
            return np.zeros_like(f)
        lo, hi = float(f[finite].min()), float(f[finite].max())
        pad = max(hi - lo, 1.0)
        f = np.where(np.isposinf(f), hi + pad, f)
        return np.where(np.isneginf(f), lo - pad, f)

    def _tell(self, population: np.ndarray, rewards: np.ndarray) -> None:
        if self._asked is None:
            raise RuntimeError("CMAES.tell called without a pending ask()")
        # pycma must be told its own (unclipped) solutions; a caller that evaluated other
        # points gets those told instead.
        if np.array_equal(population, np.clip(self._asked, -1.0, 1.0)):
            solutions = self._asked
        else:
            solutions = population
        with _private_global_rng(self):
            self.es.tell(list(solutions), list(self.fitness(rewards)))
        self._asked = None

    def _state(self) -> dict[str, Any]:
        # "es" is pickle bytes with the global numpy generator stored by reference; only
        # load_state_dict() (its unpickler) reads it back.
        return {
            "es": _dumps(self.es),
            "asked": None if self._asked is None else self._asked.copy(),
            "np_state": self._np_state,
        }

    def _load_state(self, state: dict[str, Any]) -> None:
        self.es = _loads(state["es"])
        asked = state["asked"]
        self._asked = None if asked is None else np.array(asked, dtype=np.float64)
        self._np_state = state["np_state"]

    def settings(self) -> dict[str, Any]:
        """The hyper-parameters, for plan files and logs."""
        return {**super().settings(), "sigma0": self.sigma0}
