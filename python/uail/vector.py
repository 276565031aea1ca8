"""A native vector environment: N driving environments stepped in Rust.

``gymnasium.make_vec("uail/Intersections-v0", num_envs=64,
vectorization_mode="vector_entry_point")`` builds it. Every step runs the N
simulations on Rust threads (rayon) with the GIL released. Autoreset is
Gymnasium's default NEXT_STEP: the step after an environment's episode ended
resets it (its action is ignored, reward 0, not terminated or truncated).

``reset(seed=s)`` seeds environment ``i`` with ``(s + i) mod 2**64`` (seeds
are u64: ``s`` may be any int in [0, 2**64 - 1], as for a single
:class:`~uail.envs.DriveEnv`, and the last environments wrap around to 0, 1,
... instead of overflowing; Gymnasium's own vector envs also give
environment ``i`` the seed ``s + i``); later episodes of environment ``i``
follow its seed sequence exactly as a single :class:`~uail.envs.DriveEnv`
reset with that seed and then reset without a seed would. ``seed`` may also
be a sequence of N seeds (``None`` entries continue that environment's
sequence).

One vector environment must not be stepped or reset from two threads at
once (its N environments already step in parallel): the second call raises
``RuntimeError`` saying so. ``infos`` is a dict of arrays: ``expert_action`` (N, 2),
``command`` (N,), ``progress_m`` (N,), ``goal_reached`` (N,), ``infractions``
(N, 3: collision, offroad, opposite lane counts of the step), ``seed`` (N,).
"""

from __future__ import annotations

import json
from typing import Optional, Sequence, Union

import numpy as np
from gymnasium.error import ClosedEnvironmentError
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _checks, _native
from .envs import env_spec, spaces_for

#: The most environments one vector environment holds (each takes about
#: 50 KB; 65 536 of them about 3 GB), so that a mistyped count is an error,
#: not an allocation abort.
MAX_NUM_ENVS = 65_536


class DriveVectorEnv(VectorEnv):
    """N :class:`~uail.envs.DriveEnv` s in one native batch (see the module docs)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        town: str = "town1",
        suite: Optional[str] = None,
        traffic: Optional[int] = None,
        weather: str = "clear_noon",
        observation: str = "features",
        expert: str = "normal",
        collision_terminates: bool = False,
        difficulty: str = "easy",
        render_mode: Optional[str] = None,
    ):
        if render_mode is not None:
            raise ValueError("the vector environment does not render; use uail.DriveEnv")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        _checks.integer("num_envs", num_envs, lo=1, hi=MAX_NUM_ENVS)
        spec = env_spec(
            town, suite, traffic, weather, observation, expert, collision_terminates, difficulty
        )
        self._core = _native.VecCore(json.dumps(spec), int(num_envs))
        self.num_envs = int(num_envs)
        self.render_mode = None
        self.single_observation_space, self.single_action_space = spaces_for(
            self._core.feature_dim, self._core.camera
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seeded = False

    def _live(self):
        if self._core is None:
            raise ClosedEnvironmentError("the uail vector environment is closed")
        return self._core

    def reset(
        self,
        *,
        seed: Optional[Union[int, Sequence[Optional[int]]]] = None,
        options: Optional[dict] = None,
    ):
        core = self._live()
        if options:
            raise ValueError(f"the vector environment takes no reset options, got {sorted(options)}")
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            seed = _checks.seed("seed", seed)
            seeds = [(seed + i) % 2**64 for i in range(self.num_envs)]
            d = core.reset(seeds)
            super().reset(seed=seed)
        elif seed is None:
            if not self._seeded:
                base = int(self.np_random.integers(0, 2**62))
                seeds = [base + i for i in range(self.num_envs)]
            else:
                seeds = [None] * self.num_envs
            d = core.reset(seeds)
        elif isinstance(seed, (str, bytes, float, bool, np.bool_, np.floating)):
            raise TypeError(f"seed must be an int, a sequence of {self.num_envs} ints or None, got {seed!r}")
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset needs {self.num_envs} seeds, got {len(seeds)}")
            seeds = [None if s is None else _checks.seed(f"seed[{i}]", s) for i, s in enumerate(seeds)]
            d = core.reset(seeds)
        self._seeded = True
        return d.pop("obs"), d

    def step(self, actions):
        if self._core is None:
            raise ClosedEnvironmentError("the uail vector environment is closed")
        d = self._core.step(actions)
        return d.pop("obs"), d.pop("reward"), d.pop("terminated"), d.pop("truncated"), d

    def close_extras(self, **kwargs):
        self._core = None
