"""Slow, obvious NumPy references shared by the scripts' tests."""

import numpy as np


def reference_targets(rewards, values, term, done, gamma, lam):
    """Q(lambda) returns [T, N], walking back from the end of each env's rollout; `values` is the
    bootstrap value of each step's true next state (for discrete PQN, the max over actions)."""
    T, N = rewards.shape
    out = np.zeros((T, N))
    for n in range(N):
        for t in reversed(range(T)):
            if term[t, n]:
                out[t, n] = rewards[t, n]
            elif done[t, n] or t == T - 1:  # truncation, or the rollout ends: pure bootstrap
                out[t, n] = rewards[t, n] + gamma * values[t, n]
            else:
                out[t, n] = rewards[t, n] + gamma * ((1 - lam) * values[t, n] + lam * out[t + 1, n])
    return out


def random_episode_ends(rng, T, N, p_term=0.1, p_trunc=0.1):
    """Random terminations and truncations [T, N] (N >= 5), with every case in the last two steps."""
    term = rng.random((T, N)) < p_term
    trunc = (rng.random((T, N)) < p_trunc) & ~term
    term[-2:, 0], trunc[-2:, 0] = True, False
    term[-2:, 1], trunc[-2:, 1] = False, True
    term[-2:, 2], trunc[-2:, 2] = False, False
    term[-1, 3], trunc[-2, 3] = True, True
    term[-2, 4], trunc[-1, 4] = True, True
    return term, trunc
