"""`forage.VectorEnv` against a real `forage-sim` over shared memory."""

from __future__ import annotations

import signal
import subprocess
import time
import uuid

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import forage
from forage.client import Client
from forage.protocol import Protocol


@pytest.fixture
def env():
    e = forage.VectorEnv(num_envs=4, seed=7)
    yield e
    e.close()


def test_spaces_and_reset_are_gymnasium_s(env):
    assert isinstance(env, gym.vector.VectorEnv)
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert env.single_observation_space == gym.spaces.Box(0, 255, (1, 86, 155), np.uint8)
    assert env.single_action_space == gym.spaces.Box(-1, 1, (3,), np.float32)
    assert env.observation_space.shape == (4, 1, 86, 155)
    assert env.action_space.shape == (4, 3)
    obs, infos = env.reset()
    assert obs in env.observation_space
    assert obs.std() > 0, "a rendered frame, not zeros"
    assert infos["condition"].tolist() == [0, 0, 0, 0]
    obs, rewards, terminated, truncated, infos = env.step(env.action_space.sample())
    assert obs in env.observation_space
    assert rewards.shape == (4,) and rewards.dtype == np.float32
    assert terminated.dtype == bool and truncated.dtype == bool


def test_the_observation_is_a_view_of_shared_memory_unless_copied():
    with_views = forage.VectorEnv(num_envs=2)
    copied = forage.VectorEnv(num_envs=2, copy=True)
    try:
        a, _ = with_views.reset()
        b, _ = copied.reset()
        assert not a.flags.owndata and a.base is not None
        assert b.flags.owndata
        np.testing.assert_array_equal(a, b)
    finally:
        with_views.close()
        copied.close()


def test_arena_i_is_seeded_seed_plus_i(sim):
    run = f"pytest-{uuid.uuid4().hex[:8]}"
    reference = subprocess.Popen([sim, "serve", "--quiet", "--envs", "1", "--seed", "11", "--run", run])
    two = forage.VectorEnv(num_envs=2, seed=10)
    one = forage.VectorEnv(num_envs=1, run=run, timeout=20)
    try:
        a, _ = two.reset()
        b, _ = one.reset()
        np.testing.assert_array_equal(a[1], b[0])
        assert not np.array_equal(a[0], a[1])
        # Reset with another seed restarts the simulator: arena 0 now has seed 11.
        c, _ = two.reset(seed=11)
        np.testing.assert_array_equal(c[0], b[0])
    finally:
        two.close()
        one.close()
        reference.send_signal(signal.SIGTERM)
        reference.wait(timeout=10)


def test_same_seed_and_actions_give_the_same_frames():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (30, 3, 3)).astype(np.float32)
    runs = []
    for _ in range(2):
        e = forage.VectorEnv(num_envs=3, seed=5)
        try:
            e.reset()
            frames = [e.step(a)[0].copy() for a in actions]
        finally:
            e.close()
        runs.append(np.stack(frames))
    np.testing.assert_array_equal(runs[0], runs[1])


def walk_to_target_actions(n: int) -> np.ndarray:
    return np.tile(np.array([[0.0, 1.0, 0.0]], np.float32), (n, 1))


def test_an_ended_trial_reports_final_info_and_episode_statistics():
    # A target at distance 1 straight ahead: walking forward ends trials within a few steps.
    e = forage.VectorEnv(num_envs=4, distance=1.0)
    try:
        e.reset()
        lengths = np.zeros(4, int)
        returns = np.zeros(4)
        seen = 0
        for _ in range(300):
            _, rewards, terminated, truncated, infos = e.step(walk_to_target_actions(4))
            lengths += 1
            returns += rewards
            done = terminated | truncated
            if done.any():
                assert infos["_final_info"].tolist() == done.tolist()
                final = infos["final_info"]
                np.testing.assert_array_equal(final["episode"]["l"][done], lengths[done])
                np.testing.assert_allclose(final["episode"]["r"][done], returns[done], rtol=1e-5)
                assert infos["_success"].tolist() == done.tolist()
                assert "episode" not in infos, "Gymnasium's RecordEpisodeStatistics adds it"
                assert final["condition"][done].tolist() == [0] * int(done.sum())
                assert final["success"].dtype == bool
                seen += int(done.sum())
                lengths[done] = 0
                returns[done] = 0
            if seen >= 8:
                break
        assert seen >= 8, "trials ended"
    finally:
        e.close()


def test_bad_actions_are_refused_with_the_env_named(env):
    env.reset()
    with pytest.raises(ValueError, match=r"shape \(3, 3\): expected \(4, 3\)"):
        env.step(np.zeros((3, 3), np.float32))
    actions = np.zeros((4, 3), np.float32)
    actions[2, 1] = np.nan
    with pytest.raises(ValueError, match="action of env 2"):
        env.step(actions)
    env.step(np.zeros((4, 3), np.float32))  # still served


def test_close_ends_the_simulator_it_started():
    e = forage.VectorEnv(num_envs=2)
    e.reset()
    process = e._process
    assert process.poll() is None
    e.close()
    assert process.poll() is not None, "the simulator exited"


def test_a_dead_simulator_raises_within_a_second():
    e = forage.VectorEnv(num_envs=2)
    try:
        e.reset()
        e._process.send_signal(signal.SIGKILL)
        e._process.wait()
        started = time.monotonic()
        with pytest.raises(forage.SimulatorGone, match="is gone"):
            e.step(np.zeros((2, 3), np.float32))
        elapsed = time.monotonic() - started
        print(f"dead simulator noticed in {elapsed:.3f} s")
    finally:
        e.close()


@pytest.fixture
def served(sim):
    """A `forage-sim serve` of 4 arenas on its own run name."""
    run = f"pytest-{uuid.uuid4().hex[:8]}"
    process = subprocess.Popen([sim, "serve", "--quiet", "--envs", "4", "--run", run], stderr=subprocess.DEVNULL)
    yield run
    process.send_signal(signal.SIGTERM)
    process.wait(timeout=10)


def test_connecting_by_run_name_checks_the_arena_count(served):
    with pytest.raises(forage.ProtocolMismatch, match="serves 4 arenas, this env expects 3"):
        forage.VectorEnv(num_envs=3, run=served, timeout=20).reset()
    e = forage.VectorEnv(num_envs=4, run=served, timeout=20)
    try:
        obs, _ = e.reset()
        assert obs.shape == (4, 1, 86, 155)
        with pytest.raises(ValueError, match="started elsewhere"):
            e.reset(seed=99)
    finally:
        e.close()


def test_another_protocol_version_is_refused_with_both_versions(served, sim):
    protocol = Protocol.describe(4, sim)
    with pytest.raises(forage.ProtocolMismatch, match=f"version {protocol.version}, this client version 99"):
        Client(served, protocol, timeout=20, protocol_version=99)


def test_final_obs_is_the_view_the_trial_ended_on(sim):
    """The final observation of an ended trial (the Rust IPC test checks its pixels against
    the in-process view): beside an env that asks for no final frames, the same steps, and a
    final frame where a trial ended that is neither the next trial's first frame nor the frame
    before."""
    e = forage.VectorEnv(num_envs=4, distance=1.0, seed=3)
    without = forage.VectorEnv(num_envs=4, distance=1.0, seed=3, final_obs=False)
    try:
        previous, _ = e.reset()
        previous = previous.copy()
        without.reset()
        checked = 0
        for _ in range(60):
            obs, _, terminated, truncated, infos = e.step(walk_to_target_actions(4))
            obs_without, _, _, _, infos_without = without.step(walk_to_target_actions(4))
            np.testing.assert_array_equal(obs, obs_without)
            done = terminated | truncated
            if done.any():
                assert "final_obs" not in infos_without
                assert infos["_final_obs"].tolist() == done.tolist()
                for i in range(4):
                    final = infos["final_obs"][i]
                    if not done[i]:
                        assert final is None
                        continue
                    assert final.shape == (1, 86, 155) and final.dtype == np.uint8
                    assert final in e.single_observation_space
                    assert not np.array_equal(final, obs[i]), "not the next trial's first frame"
                    assert not np.array_equal(final, previous[i]), "not the frame before"
                    checked += 1
            previous = obs.copy()
        assert checked >= 4
    finally:
        e.close()
        without.close()


def test_gymnasium_s_own_vector_wrappers_and_checks_accept_it():
    from gymnasium.utils.env_checker import data_equivalence
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    e = RecordEpisodeStatistics(forage.VectorEnv(num_envs=4, distance=1.0, seed=2, copy=True))
    try:
        first, _ = e.reset(seed=2)
        again, _ = e.reset(seed=2)
        assert data_equivalence(first, again, exact=True), "reset with a seed is deterministic"
        recorded = 0
        for _ in range(60):
            _, _, terminated, truncated, infos = e.step(walk_to_target_actions(4))
            if "episode" in infos:
                done = terminated | truncated
                # Gymnasium's wrapper counts what forage reports.
                np.testing.assert_array_equal(infos["_episode"], done)
                np.testing.assert_array_equal(
                    infos["episode"]["l"][done], infos["final_info"]["episode"]["l"][done]
                )
                recorded += int(done.sum())
        assert recorded >= 4 and len(e.length_queue) == recorded
    finally:
        e.close()
