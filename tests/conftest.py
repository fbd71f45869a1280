"""Shared fixtures and independent NumPy oracles for the tests."""

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# One CPU device in the tests (and their subprocesses) unless a test asks for more: the CLI would otherwise
# split the CPU into one device per core (--cpu-devices), whichever test first starts JAX.
os.environ.setdefault("JAX_NUM_CPU_DEVICES", "1")
# Many tests (and the subprocesses and notebook kernel they start, which inherit the environment) compile
# the same programs: JAX's persistent cache turns the repeats into disk reads. Same program, same bits.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      os.path.join(os.path.dirname(os.path.dirname(__file__)), ".pytest_cache", "jax"))
# Programs of every size: the two xdist workers and the subprocesses compile many of the same small ones (5 % of
# the CPU time on the eager-heavy files, measured cold; docs/performance.md).
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# The suite's time is mostly XLA compiling small programs: without most of XLA's optimisations a tiny chain
# sweep takes 28-30 % less CPU (docs/performance.md). The numbers are the same to the rounding, not to
# the bit: tests/test_bit_identity.py compares the default compilation, what a user runs, in subprocesses.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

settings.register_profile(
    "default", deadline=None, max_examples=25,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.load_profile("default")


def numpy_value_iteration(dense_P, R, gamma, temperature=None, tol=1e-12, max_iters=100_000):
    """Brute-force float64 value iteration on dense ``P[S, A, S]``, ``R[S, A]`` -> ``Q[S, A]``."""
    R = np.asarray(R, np.float64)
    V = np.zeros(R.shape[0])
    for _ in range(max_iters):
        Q = R + gamma * dense_P @ V
        if temperature is None:
            V_new = Q.max(axis=1)
        else:
            m = Q.max(axis=1)
            V_new = m + temperature * np.log(np.exp((Q - m[:, None]) / temperature).sum(axis=1))
        if np.max(np.abs(V_new - V)) < tol:
            V = V_new
            break
        V = V_new
    return R + gamma * dense_P @ V


def numpy_successor_value_iteration(next_state, next_prob, R, gamma, tol=1e-12, max_iters=100_000):
    """Hard float64 value iteration on successor lists, with NumPy fancy indexing."""
    next_state, next_prob = np.asarray(next_state), np.asarray(next_prob, np.float64)
    R = np.asarray(R, np.float64)
    V = np.zeros(R.shape[0])
    for _ in range(max_iters):
        V_new = (R + gamma * np.sum(next_prob * V[next_state], axis=-1)).max(axis=1)
        done = np.max(np.abs(V_new - V)) < tol
        V = V_new
        if done:
            break
    return R + gamma * np.sum(next_prob * V[next_state], axis=-1)


def random_mdp_arrays(rng, num_states, num_actions, num_succ):
    """Random successor lists with probabilities (some zero) summing to one."""
    next_state = rng.integers(0, num_states, size=(num_states, num_actions, num_succ))
    weights = rng.random((num_states, num_actions, num_succ))
    weights[rng.random(weights.shape) < 0.3] = 0.0
    weights[..., 0] += 1e-3
    return next_state, weights / weights.sum(axis=-1, keepdims=True)


@pytest.fixture
def default_compilation():
    """XLA's default optimisations for the test's compilations (a user's bits, where a test asserts bits of two
    code paths), every JAX cache cleared before and after so that no program crosses the switch."""
    import jax

    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    jax.clear_caches()
    yield
    jax.config.update("jax_disable_most_optimizations", before)
    jax.clear_caches()


@pytest.fixture(scope="session")
def object_task():
    from birl_jax.tasks import object_collecting

    return object_collecting()


def pytest_terminal_summary(terminalreporter):
    """Say how many bit-identity fixture comparisons ran (tests/test_bit_identity.py), so that a run where they
    did not is seen in CI's summary."""
    ran = [r for reports in terminalreporter.stats.values() for r in reports
           if "test_bit_identity" in getattr(r, "nodeid", "") and getattr(r, "when", "") == "call"]
    if not ran:
        return
    reports = [r for r in ran if r.outcome == "passed"]
    arrays = [value for r in reports for key, value in r.user_properties if key == "bit_identity_arrays"]
    terminalreporter.write_line(f"bit identity: {len(arrays)} fixture comparisons ran ({sum(arrays)} arrays equal "
                                "to the reference commit's)")


def wait_for_first_chunk(process, out: str, timeout: float = 300.0) -> None:
    """Return as soon as a sweep's ``process`` has written its first chunk file in ``out/chunks`` (it must still
    be running)."""
    import time

    chunks, deadline = os.path.join(out, "chunks"), time.monotonic() + timeout
    while not (os.path.isdir(chunks) and any(n.endswith(".npz") for n in os.listdir(chunks))):
        assert process.poll() is None, process.stdout.read()
        assert time.monotonic() < deadline, f"no chunk within {timeout:.0f} s"
        time.sleep(0.02)


def kill_after_first_chunk(process, out: str, timeout: float = 300.0) -> None:
    """SIGKILL a sweep's ``process`` as soon as its first chunk file lands in ``out/chunks`` (what a crash
    mid-sweep leaves), then reap it."""
    import signal

    wait_for_first_chunk(process, out, timeout)
    process.send_signal(signal.SIGKILL)
    process.wait()
