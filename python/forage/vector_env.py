"""`forage.VectorEnv`: forage's arenas as a Gymnasium 1.x vector environment over shared memory."""

from __future__ import annotations

import signal
import subprocess
import time
import uuid
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ._binaries import binary
from .client import Client, SimulatorGone
from .protocol import Protocol

#: Condition codes (the `condition` column) by name, as the competition numbers them.
CONDITIONS = {"normal": 0, "fog": 1, "clutter": 2, "contrast": 4, "rdk": 5}
CONDITION_NAMES = {code: name for name, code in CONDITIONS.items()}


class VectorEnv(gym.vector.VectorEnv):
    """`num_envs` forage arenas stepped in one `forage-sim` process, seen over iceoryx2 shared
    memory.

    - `run=None` starts a simulator of its own (`forage-sim serve`, with `condition`,
      `distance`, `seed` and any `sim_args`) and ends it on `close`; a run name connects to a
      simulator that is already serving that run.
    - Observations are uint8 `[num_envs, 1, 86, 155]` **views of the shared-memory frames**:
      valid until the next `step`, `reset` or `close` (copy them to keep them, as a rollout
      buffer does), or pass `copy=True`.
    - Arena `i` is seeded `seed + i`. forage's arenas reset themselves in the step that ends a
      trial, so the autoreset mode is `SAME_STEP`: that step returns the new trial's first
      observation, and `infos["final_info"]` (with mask `infos["_final_info"]`) the ended
      trial's `success`, `condition` and `episode` (`r` return, `l` length, `t` seconds since
      the env started), as Gymnasium's `RecordEpisodeStatistics` names them, and
      `infos["final_obs"]` (mask `infos["_final_obs"]`) the view the trial ended on (an object
      array: a uint8 `[1, 86, 155]` copy where a trial ended, None elsewhere). The simulator
      renders those views only for a client that asks (`final_obs=True`, the default): one
      more render of the batch on steps where a trial ends. `success` is in `infos` itself
      too, with a mask; `episode` only in `final_info`, since Gymnasium's
      `RecordEpisodeStatistics` wrapper adds `infos["episode"]` itself (and refuses an env
      that has it); it counts the same lengths.
    - `infos["condition"]` and `infos["distance"]` describe each arena's current trial.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 64,
        run: str | None = None,
        condition: str = "normal",
        distance: float | None = None,
        seed: int = 0,
        sim_args: Sequence[str] = (),
        copy: bool = False,
        final_obs: bool = True,
        timeout: float = 60.0,
        sim: str | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs {num_envs}: expected at least 1")
        if distance is not None and not (np.isfinite(distance) and distance > 0):
            raise ValueError(f"distance {distance}: expected a positive number")
        self.num_envs = num_envs
        self._sim_path = sim or binary("forage-sim")
        self.protocol = Protocol.describe(num_envs, self._sim_path)
        frame = (1, self.protocol.height, self.protocol.width)
        self.single_observation_space = gym.spaces.Box(0, 255, frame, np.uint8)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (self.protocol.action_dims,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._owns_sim = run is None
        self.run = run or f"py-{uuid.uuid4().hex[:12]}"
        self._condition = condition
        self._distance = distance
        self._seed = seed
        self._sim_args = list(sim_args)
        self._copy = copy
        self._final_obs = final_obs
        self._timeout = timeout
        self._process: subprocess.Popen | None = None
        self._client: Client | None = None
        self._started = time.monotonic()
        self._previous_condition = np.zeros(num_envs, np.uint8)
        self._start_simulator()

    # The simulator --------------------------------------------------------------------------

    def _start_simulator(self) -> None:
        if not self._owns_sim:
            return
        command = [
            self._sim_path, "serve", "--quiet",
            "--run", self.run,
            "--envs", str(self.num_envs),
            "--seed", str(self._seed),
            "--condition", self._condition,
        ]
        if self._distance is not None:
            command += ["--distance", str(self._distance)]
        command += self._sim_args
        self._process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def _stop_simulator(self) -> None:
        process, self._process = self._process, None
        if process is None:
            return
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if process.stderr is not None:
            process.stderr.close()

    def _simulator_alive(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def _simulator_exit(self) -> str:
        """What the simulator this env started said when it exited."""
        if self._process is None or self._process.poll() is None:
            return ""
        err = self._process.stderr.read().decode(errors="replace").strip() if self._process.stderr else ""
        return f" (exit status {self._process.returncode}{': ' + err.splitlines()[-1] if err else ''})"

    def _connect(self) -> None:
        alive = self._simulator_alive if self._owns_sim else None
        try:
            self._client = Client(
                self.run, self.protocol, self._timeout, alive=alive, final_frames=self._final_obs
            )
        except SimulatorGone as e:
            raise SimulatorGone(f"{e}{self._simulator_exit()}") from None

    # Gymnasium ------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Starts over: every arena at the start of a trial. A new `seed` restarts the
        simulator this env started (arena i gets seed + i); a simulator found by run name
        keeps its own seed, so a seed is refused there."""
        super().reset(seed=seed)
        if seed is not None and seed != self._seed:
            if not self._owns_sim:
                raise ValueError(
                    f"seed {seed}: the simulator of run {self.run!r} was started elsewhere with its "
                    "own --seed; pass run=None to let this env start (and seed) one"
                )
            self._close_client()
            self._stop_simulator()
            self._seed = seed
            self._start_simulator()
        # A new connection gets the batch as it started (the server resets it for each client).
        self._close_client()
        self._connect()
        self._started = time.monotonic()
        self._previous_condition = self._client.section("condition").copy()
        return self._observation(), {
            "condition": self._previous_condition.copy(),
            "distance": self._client.section("distance").copy(),
        }

    def step(self, actions: np.ndarray):
        if self._client is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, dtype=np.float32)
        expected = (self.num_envs, self.protocol.action_dims)
        if actions.shape != expected:
            raise ValueError(f"actions of shape {actions.shape}: expected {expected}")
        bad = np.flatnonzero(~np.isfinite(actions).all(axis=1))
        if bad.size:
            raise ValueError(
                f"action of env {bad[0]} is {actions[bad[0]].tolist()}: expected finite numbers "
                "(they are clipped to [-1, 1])"
            )
        try:
            self._client.step(actions)
        except SimulatorGone as e:
            raise SimulatorGone(f"{e}{self._simulator_exit()}") from None
        c = self._client
        rewards = c.section("rewards").copy()
        terminated = c.section("terminated").astype(bool)
        truncated = c.section("truncated").astype(bool)
        condition = c.section("condition").copy()
        infos: dict[str, Any] = {"condition": condition, "distance": c.section("distance").copy()}
        done = terminated | truncated
        if done.any():
            ended = {
                "success": c.section("success").astype(bool),
                "condition": self._previous_condition.copy(),
                "episode": {
                    "r": c.section("episode_return").copy(),
                    "l": c.section("episode_length").astype(np.int64),
                    "t": np.full(self.num_envs, round(time.monotonic() - self._started, 6)),
                },
            }
            infos["final_info"] = ended
            infos["_final_info"] = done
            if c.final_frames:
                views = c.section("final_frames").reshape(self.observation_space.shape)
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(done):
                    final_obs[i] = views[i].copy()
                infos["final_obs"] = final_obs
                infos["_final_obs"] = done
            # Not `episode`: Gymnasium's RecordEpisodeStatistics wrapper adds that key and
            # refuses an env that already has it.
            infos["success"] = ended["success"]
            infos["_success"] = done
        self._previous_condition = condition
        return self._observation(), rewards, terminated, truncated, infos

    def _observation(self) -> np.ndarray:
        frames = self._client.section("frames").reshape(self.observation_space.shape)
        return frames.copy() if self._copy else frames

    def _close_client(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def close_extras(self, **kwargs: Any) -> None:
        """Says goodbye and ends the simulator this env started."""
        self._close_client()
        self._stop_simulator()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
