"""Gymnasium environments of the bundled driving simulator.

Observations (``observation="features"``, the default) are the 28-entry
float32 feature vector of ``uail::drive::observation::FEATURE_NAMES``
(:data:`FEATURE_NAMES`). With ``observation="camera"`` they are a dict
``{"image": uint8 (64, 64, 3), "features": float32 (5,)}``: the ego-centric
bird's-eye raster in height × width × channel (RGB) layout, 0.5 m per pixel,
the car at row 48 / column 32 facing up, plus ``[speed / 10, command
one-hot (follow, left, right, straight)]``.

Actions are ``[steer, throttle]`` in [-1, 1] (float32; negative throttle
brakes), held for one 0.1 s control step. A finite value outside [-1, 1]
acts as the nearest bound (the car clips it); the collector stores actions
clipped the same way, so its ``executed`` and labels are what the car did.

``info`` after :meth:`DriveEnv.reset` holds ``command``, ``expert_action``,
``seed``, ``case`` and ``weather``; after :meth:`DriveEnv.step` it holds
``command`` (0 follow, 1 left, 2 right, 3 straight), ``expert_action`` (the
bundled expert's action in the new state), ``progress_m`` (metres driven),
``goal_reached`` and ``infractions`` (a tuple of kinds: ``collision``,
``offroad``, ``opposite_lane``).
"""

from __future__ import annotations

import json
import os
from typing import Any, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ClosedEnvironmentError

from . import _checks, _native

FEATURE_NAMES: tuple = tuple(_native.feature_names())
WEATHERS: tuple = tuple(_native.weather_names())
SUITES: tuple = tuple(_native.suite_names())


def _camel(name: str) -> str:
    return "".join(part.capitalize() for part in name.split("_"))


#: Gymnasium id of each bundled suite, plus ``"drive"`` for ``uail/Drive-v0``.
ENV_IDS: dict = {s: f"uail/{_camel(s)}-v0" for s in SUITES}
ENV_IDS["drive"] = "uail/Drive-v0"

_OPTIONS = {"case", "weather"}


def env_spec(
    town: str = "town1",
    suite: Optional[str] = None,
    traffic: Optional[int] = None,
    weather: str = "clear_noon",
    observation: str = "features",
    expert: str = "normal",
    collision_terminates: bool = False,
    difficulty: str = "easy",
) -> dict:
    """The environment's keyword arguments as the native core reads them.

    Types are checked here (an error names the keyword; ``"no"`` is not a
    bool, ``2.0`` not a count), values by the crate.
    """
    if traffic is not None and (isinstance(traffic, bool) or not isinstance(traffic, (int, np.integer)) or traffic < 0):
        raise ValueError(f"traffic must be a non-negative int, got {traffic!r}")
    if isinstance(town, os.PathLike):
        town = os.fspath(town)
    return {
        "town": _checks.string("town", town),
        "suite": _checks.string("suite", suite, none=True),
        "traffic": None if traffic is None else _checks.integer("traffic", traffic),
        "weather": _checks.string("weather", weather),
        "observation": _checks.string("observation", observation),
        "expert": _checks.string("expert", expert),
        "collision_terminates": _checks.boolean("collision_terminates", collision_terminates),
        "difficulty": _checks.string("difficulty", difficulty),
    }


def spaces_for(feature_dim: int, camera: bool):
    """(observation_space, action_space) of one environment."""
    features = spaces.Box(-np.inf, np.inf, shape=(feature_dim,), dtype=np.float32)
    if camera:
        observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, shape=(64, 64, 3), dtype=np.uint8),
                "features": features,
            }
        )
    else:
        observation_space = features
    action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    return observation_space, action_space


class DriveEnv(gym.Env):
    """The driving task as a Gymnasium environment.

    Args:
        town: ``"town1"``, ``"town2"`` or the path of a map file.
        suite: a suite name (``intersections``, ``straight``, ``one_turn``,
            ``navigation``, ``navigation_dynamic``, ``lane_keeping``; the
            ids are in :data:`ENV_IDS`): each episode drives one of its
            cases; ``None`` draws random routes. ``lane_keeping`` drives long
            routes under lateral gusts and a road crown, no traffic.
        traffic: number of NPC cars (default: the suite's; 20 without one).
        weather: a weather name, or ``"all"``, ``"train"``, ``"test"`` to draw
            one per episode from that set.
        observation: ``"features"`` or ``"camera"``.
        expert: the bundled expert's style in ``info["expert_action"]``
            (``normal``, ``cautious``, ``sporty``).
        collision_terminates: end the episode at the first collision.
        difficulty: the simulator's preset, ``"easy"`` (default), ``"paper"``
            or ``"hard"``: traffic density, traffic lights, feature noise,
            actuation delay and speed limit, as in docs/DRIVE.md.
        render_mode: ``None`` or ``"rgb_array"`` (a 256 × 256 bird's-eye view).

    ``reset(seed=s)`` starts a seed sequence: the episode runs on seed ``s``
    (an int in [0, 2**64 - 1]) and each later ``reset()`` without a seed on
    the next seed of the sequence. ``options`` may hold ``case`` (a suite
    case index) and ``weather`` (one weather name). A reset that raises
    (an unknown option, a case out of range) changes nothing: the seed
    sequence, ``np_random`` and the episode in progress stay as they were.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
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
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._spec = env_spec(
            town, suite, traffic, weather, observation, expert, collision_terminates, difficulty
        )
        self._core = _native.DriveCore(json.dumps(self._spec))
        self.observation_space, self.action_space = spaces_for(self._core.feature_dim, self._core.camera)
        self._seeded = False

    @property
    def num_cases(self) -> int:
        """Number of suite cases (0 with random routes)."""
        return self._live().num_cases

    def _live(self):
        if self._core is None:
            raise ClosedEnvironmentError("the uail environment is closed")
        return self._core

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        core = self._live()
        # Everything is checked before any state changes, and the native
        # reset (which checks the case) runs before the seed sequence and
        # np_random move on: a reset that raises leaves them as they were.
        if seed is not None:
            seed = _checks.seed("seed", seed)
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        options = dict(options or {})
        unknown = set(options) - _OPTIONS
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)} (known: {sorted(_OPTIONS)})")
        case = options.get("case")
        if case is not None:
            case = _checks.integer("options['case']", case)
        weather = _checks.string("options['weather']", options.get("weather"), none=True)
        if seed is not None:
            out = core.reset(seed, case, weather)
            super().reset(seed=seed)
            self._seeded = True
            return out
        if not self._seeded:
            rng = self.np_random
            state = rng.bit_generator.state
            drawn = int(rng.integers(0, 2**63))
            try:
                out = core.reset(drawn, case, weather)
            except BaseException:
                rng.bit_generator.state = state
                raise
            self._seeded = True
            return out
        return core.reset(None, case, weather)

    def step(self, action):
        if self._core is None:
            raise ClosedEnvironmentError("the uail environment is closed")
        return self._core.step(action)

    def render(self):
        if self.render_mode == "rgb_array":
            return self._live().render(4)
        return None

    def pose(self) -> tuple:
        """Ego ``(x, y, heading, speed)``: privileged state, for plots and tests."""
        return tuple(self._live().pose())

    def close(self):
        self._core = None


def register_envs() -> None:
    """Registers one id per bundled suite and ``uail/Drive-v0`` (idempotent)."""
    for suite, env_id in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        kwargs: dict[str, Any] = {} if suite == "drive" else {"suite": suite}
        gym.register(
            id=env_id,
            entry_point="uail.envs:DriveEnv",
            vector_entry_point="uail.vector:DriveVectorEnv",
            kwargs=kwargs,
        )
