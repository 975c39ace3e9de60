"""Training environment of §IV-C: Gymnasium/SB3 conformance, reward, dynamics, resets, batching."""
import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import load_vehicle
from sim.batched_env import BatchedHoverEnv
from sim.env import (ACTION_SCALE_N, DT_S, EPISODE_STEPS, SAFETY_BOX, HoverTask, QuadHoverEnv, make_env,
                     reward)

VEHICLE = load_vehicle(DEFAULT_VEHICLE)
MODEL = QuadModel.from_vehicle(VEHICLE)
K = nominal_gain(VEHICLE)


# The observation space is unbounded on purpose (the terminating observation lies outside the
# safety box by a gain-dependent amount); Gymnasium's checker only advises against that.
@pytest.mark.filterwarnings("ignore:.*observation space (minimum|maximum) value is")
def test_env_checkers():
    gym_check_env(QuadHoverEnv(VEHICLE), skip_render_check=True)
    sb3_check_env(make_env(VEHICLE), warn=True)


def test_reward_both_branches():
    s = np.zeros(12)
    assert reward(s) == pytest.approx(1.0)
    far = s.copy()
    far[0:3] = [0.6, 0.0, -0.8]  # ||p_e|| = 1 m
    far[5], far[9:12] = 0.5, [3.0, 0.0, 0.0]  # rates ignored far away
    assert reward(far) == pytest.approx(0.8 * math.exp(-2.0) + 0.2 * math.exp(-0.5))
    near = s.copy()
    near[1], near[5], near[9:12] = -0.2, -0.1, [0.0, 0.3, 0.4]  # ||nu|| = 0.5
    assert reward(near) == pytest.approx(0.6 * math.exp(-0.4) + 0.2 * math.exp(-0.1) + 0.2 * math.exp(-1.0))
    edge = s.copy()
    edge[2] = 0.3  # on the threshold: the "otherwise" branch
    assert reward(edge) == pytest.approx(0.6 * math.exp(-0.6) + 0.2 + 0.2)
    np.testing.assert_allclose(reward(np.stack([far, near])), [reward(far), reward(near)])


def test_reset_starts_at_origin_with_reference_in_ball():
    env = QuadHoverEnv(VEHICLE)
    refs = []
    for k in range(400):
        obs, info = env.reset(seed=k)
        np.testing.assert_array_equal(env.state, 0.0)
        np.testing.assert_allclose(obs, -info["reference"], rtol=1e-6)  # s = state - reference
        assert not info["reference"][3:].any()
        refs.append(info["reference"][0:3])
    r = np.linalg.norm(refs, axis=1)
    assert r.max() <= 2.0
    # uniform in the ball: (r/R)^3 is uniform on [0, 1]
    assert abs(np.mean((r / 2.0) ** 3) - 0.5) < 0.05
    assert abs(np.mean(np.array(refs)[:, 2] > 0) - 0.5) < 0.1
    obs, _ = env.reset(seed=0, options={"reference": [1.4, 0.0, 0.0]})
    np.testing.assert_allclose(obs[:3], [-1.4, 0.0, 0.0], rtol=1e-6)
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    np.testing.assert_array_equal(a, b)


def test_step_is_euler_of_the_model_with_random_alpha():
    env = QuadHoverEnv(VEHICLE)
    env.reset(seed=5)
    action = np.array([0.5, -1.0, 0.25, 2.0], dtype=np.float32)  # 2.0 is clipped to 1
    alphas = []
    for _ in range(50):
        state0, ref = env.state.copy(), env.reference.copy()
        obs, r, term, trunc, info = env.step(action)
        u_nn = ACTION_SCALE_N * np.clip(action, -1, 1)
        expect = state0 + DT_S * MODEL.closed_loop(state0 - ref, K, u_nn, info["alpha"])
        np.testing.assert_allclose(env.state, expect, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(obs, (expect - ref).astype(np.float32))
        assert r == pytest.approx(float(reward(expect - ref)))
        assert type(term) is bool and type(trunc) is bool and not trunc
        alphas.append(info["alpha"])
    alphas = np.array(alphas)
    assert np.all(alphas >= np.array(VEHICLE.alpha_lower)) and np.all(alphas <= np.array(VEHICLE.alpha_upper))
    assert np.unique(alphas[:, 0]).size == len(alphas)  # drawn anew every step
    assert alphas.std(axis=0).min() > 0.02  # spread over the +-0.05 box


def test_zero_action_is_the_nominal_loop():
    """With u_NN = 0 the PD loop alone pulls the vehicle toward the reference."""
    env = make_env(VEHICLE)
    obs, _ = env.reset(seed=0, options={"reference": [1.0, 0.0, 0.0]})
    for _ in range(200):
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    assert obs[6] > 0.1  # moving +x: velocity error = vx - 0 > 0
    assert abs(obs[0]) < 1.0


def test_termination_outside_safety_box_and_truncation():
    env = QuadHoverEnv(VEHICLE)
    env.reset(seed=0)
    env.state = env.reference.copy()
    env.state[3] = SAFETY_BOX[3] - 1e-9  # roll at the edge, rolling further
    env.state[9] = 5.0
    _, _, term, trunc, _ = env.step(np.zeros(4, dtype=np.float32))
    assert term and not trunc
    wrapped = make_env(VEHICLE, max_episode_steps=7)
    wrapped.reset(seed=0)
    flags = [wrapped.step(np.zeros(4, dtype=np.float32))[3] for _ in range(7)]
    assert flags == [False] * 6 + [True]
    assert make_env(VEHICLE)._max_episode_steps == EPISODE_STEPS


def test_batched_matches_task_step_and_autoresets():
    n, steps = 8, 5
    env = BatchedHoverEnv(n, VEHICLE, max_episode_steps=steps)
    env.seed(123)
    obs = env.reset()
    shadow = np.random.default_rng(123)  # the same stream, replayed through the shared task code
    task = HoverTask.from_vehicle(VEHICLE)
    ref = task.sample_reference(shadow, n)
    state = np.zeros((n, 12))
    np.testing.assert_allclose(obs, (state - ref).astype(np.float32))
    actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, n, 4))
    for k in range(steps):
        env.step_async(actions[k])
        obs, rew, dones, infos = env.step_wait()
        alpha = task.sample_alpha(shadow, n)
        state = task.euler_step(state, ref, ACTION_SCALE_N * actions[k], alpha)
        np.testing.assert_allclose(rew, reward(state - ref), rtol=1e-6)
        if k < steps - 1:
            assert not dones.any()
            np.testing.assert_allclose(obs, (state - ref).astype(np.float32), rtol=1e-6)
    # all episodes hit the time limit together: terminal obs kept, envs reset at the origin
    assert dones.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        np.testing.assert_allclose(info["terminal_observation"], (state - ref)[i].astype(np.float32), rtol=1e-6)
    new_ref = task.sample_reference(shadow, n)
    np.testing.assert_allclose(obs, (-new_ref).astype(np.float32), rtol=1e-6)
    assert dones.dtype == bool and rew.dtype == np.float32 and obs.dtype == np.float32


def test_batched_terminates_single_env_outside_box():
    env = BatchedHoverEnv(4, VEHICLE)
    env.seed(0)
    env.reset()
    env.state[2] = env.reference[2].copy()
    env.state[2, 0] += SAFETY_BOX[0] + 0.1  # env 2 is 4.1 m off in x
    env.step_async(np.zeros((4, 4)))
    _, _, dones, infos = env.step_wait()
    assert dones.tolist() == [False, False, True, False]
    assert infos[2]["TimeLimit.truncated"] is False
    assert infos[2]["terminal_observation"][0] > SAFETY_BOX[0]
    np.testing.assert_array_equal(env.state[2], 0.0)
    assert env.steps.tolist() == [1, 1, 0, 1]


def test_batched_reproducible_and_attr_api():
    a, b = BatchedHoverEnv(3, VEHICLE), BatchedHoverEnv(3, VEHICLE)
    a.seed(9), b.seed(9)
    np.testing.assert_array_equal(a.reset(), b.reset())
    assert a.get_attr("max_episode_steps") == [EPISODE_STEPS] * 3
    assert a.env_is_wrapped(object) == [False] * 3
    with pytest.raises(ValueError, match="num_envs"):
        BatchedHoverEnv(0, VEHICLE)
