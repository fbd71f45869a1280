"""The learner's step on the object task: seed-steps per second, JAX against NumPy.

Usage: ``python benchmarks/bench_learner.py [--runs 1,8,64] [--n-reward 1000] [--repeats 3]``

One learner step (the default ``history`` scheme: re-scoring the whole
history, resampling, ``reward_moves`` Metropolis-Hastings moves each with a
fresh value iteration, the profile-table pair filter), with a history of
``--filled`` steps, is timed

- in JAX: ``jit(vmap(step))`` over R runs, compile and steady state apart
  (median of repeats, ``block_until_ready``);
- in NumPy: a straightforward implementation of the same step, looping over
  runs, vectorised with NumPy inside a run (its rate per run does not depend on
  R, so it is measured on one run).

Seed-steps per second = runs x steps / second.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax import __version__, object_collecting
from birl_jax.bench import median_time
from birl_jax.feedback import PROFILE_TABLE
from birl_jax.learner import History, LearnerConfig, make_learner


def filled_state(learner, task, rng_key, filled: int, max_steps: int):
    """An initial learner state whose history holds ``filled`` random steps."""
    state = learner.init(rng_key)
    keys = jax.random.split(jax.random.fold_in(rng_key, 1), 3)
    history = History(
        jax.random.randint(keys[0], (max_steps,), 0, task.num_states),
        jax.random.randint(keys[1], (max_steps,), 0, task.num_actions),
        jax.random.randint(keys[2], (max_steps,), 0, learner.vocabulary.num_utterances),
        jnp.int32(filled),
    )
    return state._replace(history=history)


class NumpyLearner:
    """The same step in plain NumPy, for one run (pure prior, profile-table pairs)."""

    def __init__(self, task, learner, state):
        self.task, self.config, self.vocab = task, learner.config, learner.vocabulary
        as_np = lambda tree: jax.tree.map(lambda leaf: np.array(leaf), tree)  # noqa: E731
        self.s = as_np(state)
        self.next_state = np.asarray(task.mdp.next_state)
        self.next_prob = np.asarray(task.mdp.next_prob)
        self.gamma = float(task.mdp.gamma)
        self.known = np.asarray(self.vocab.known_meanings)
        self.unknown = np.asarray(self.vocab.unknown_indices)
        self.rng = np.random.default_rng(0)

    def reward(self, collect, dest):
        return np.asarray(self.task.reward(type(self.s.rewards.hypotheses)(collect, dest)))

    def solve(self, R):
        V = np.zeros(R.shape[:-1], np.float32)
        for _ in range(self.config.vi_iters - 1):
            V = (R + self.gamma * np.sum(self.next_prob * V[..., self.next_state], -1)).max(-1)
        return R + self.gamma * np.sum(self.next_prob * V[..., self.next_state], -1)

    def features(self, q, h):
        qh = q[:, h.states, :]
        mask = qh >= qh.max(-1, keepdims=True) - self.config.tie_tol
        named = mask / mask.sum(-1, keepdims=True)
        return named, np.take_along_axis(mask, np.broadcast_to(h.actions[None, :, None], mask.shape[:2] + (1,)), -1)[..., 0]

    def profile_lik(self, named, pc, emission_g):  # emission_g [8, T, F] -> [N, T, 8]
        A = named.shape[-1]
        out = np.empty(named.shape[:2] + (8,))
        for k in range(8):
            resp = [np.einsum("nta,ta->nt", named, emission_g[k, :, :A])] + [
                np.broadcast_to(emission_g[k, :, A + i], pc.shape) for i in range(3)]
            out[..., k] = pc * resp[PROFILE_TABLE[k, 0]] + (1 - pc) * resp[PROFILE_TABLE[k, 1]]
        return out

    def table_pair_ll(self, tables, h, pbar, valid):
        full = np.tile(self.known, (tables.shape[0], 1))
        full[:, self.unknown] = tables
        counts = np.stack([(full == f).sum(1) for f in range(self.vocab.num_meanings)], 1)
        m = full[:, h.utterances]
        q = pbar[np.arange(m.shape[1])[None, :], :, m]  # [G, T, 8]
        c = np.take_along_axis(counts, m, 1)[..., None]
        lik = (1 - self.config.epsilon) * q / c + self.config.epsilon / self.vocab.num_utterances
        return np.where(valid[None, :, None], np.log(lik), 0).sum(1)

    def step(self, x, a, g):
        s, cfg, rng = self.s, self.config, self.rng
        r, h = s.rewards, s.history
        i = int(h.count)
        h.states[i], h.actions[i], h.utterances[i] = x, a, g
        h = h._replace(count=np.int32(i + 1))
        valid = np.arange(h.states.shape[0]) < h.count
        mixture = np.exp(s.mixtures.log_weights - np.logaddexp.reduce(s.mixtures.log_weights))
        emission_g = np.swapaxes(s.profile_emission[:, :, h.utterances], 1, 2)  # [8, T, F]

        def scores(q):
            named, pc = self.features(q, h)
            lik = self.profile_lik(named, pc, emission_g) @ mixture
            return np.where(valid, np.log(np.where(valid, lik, 1)), 0).sum(1)

        sc = scores(r.q_values)
        log_w = r.log_weights + sc[r.slot] - r.log_lik[r.slot]
        w = np.exp(log_w - np.logaddexp.reduce(log_w))
        slot = r.slot
        if 1 / np.sum(w**2) < cfg.ess_threshold * len(w):
            pos = (rng.random() + np.arange(len(w))) / len(w)
            slot = slot[np.minimum(np.searchsorted(np.cumsum(w), pos), len(w) - 1)]
            log_w = np.full(len(w), -np.log(len(w)))
        movers = rng.permutation(cfg.n_reward)[: cfg.num_reward_moves]
        parents = slot[movers]
        collect, dest = r.hypotheses.collect[parents].copy(), r.hypotheses.dest[parents].copy()
        which = rng.integers(0, collect.shape[1], len(movers))
        flip = rng.random(len(movers)) < 0.5
        collect[flip, which[flip]] = ~collect[flip, which[flip]]
        dest[~flip, which[~flip]] = rng.integers(0, self.task.size**2, (~flip).sum())
        q_new = self.solve(self.reward(collect, dest))
        sc_new = scores(q_new)
        free = np.nonzero(np.bincount(slot, minlength=len(sc)) == 0)[0][: len(movers)]
        accept = np.log(rng.random(len(movers))) < sc_new - sc[parents]
        r.hypotheses.collect[free], r.hypotheses.dest[free] = collect, dest
        r.q_values[free], sc[free] = q_new, sc_new
        slot = slot.copy()
        slot[movers] = np.where(accept, free, parents)
        # profile-table pairs
        named, pc = self.features(r.q_values, h)
        sw = np.bincount(slot, weights=np.exp(log_w - np.logaddexp.reduce(log_w)), minlength=len(sc))
        A = named.shape[-1]
        pbar = np.zeros((len(valid), 8, A + 3))
        for k in range(8):
            for column, weight in ((0, pc), (1, 1 - pc)):
                response = PROFILE_TABLE[k, column]
                if response == 0:
                    pbar[:, k, :A] += np.einsum("n,nt,nta->ta", sw, weight, named)
                else:
                    pbar[:, k, A + response - 1] += sw @ weight
        tables = s.tables.tables.copy()
        for _ in range(cfg.table_moves):
            ll = np.logaddexp.reduce(self.table_pair_ll(tables, h, pbar, valid), axis=1)
            proposal = tables.copy()
            word = rng.integers(0, tables.shape[1], len(tables))
            proposal[np.arange(len(tables)), word] = rng.integers(0, self.vocab.num_meanings, len(tables))
            ll_new = np.logaddexp.reduce(self.table_pair_ll(proposal, h, pbar, valid), axis=1)
            tables = np.where((np.log(rng.random(len(tables))) < ll_new - ll)[:, None], proposal, tables)
        pair = self.table_pair_ll(tables, h, pbar, valid)
        self.s = s._replace(history=h, rewards=r._replace(slot=slot, log_weights=log_w, log_lik=sc),
                            tables=s.tables._replace(tables=tables))
        return pair


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="1,8,64")
    parser.add_argument("--n-reward", type=int, default=1000)
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--filled", type=int, default=100, help="history steps already seen")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--numpy-steps", type=int, default=3)
    args = parser.parse_args()

    task = object_collecting()
    config = LearnerConfig(n_reward=args.n_reward, max_steps=args.max_steps)
    learner = make_learner(task, config)
    print(f"birl_jax {__version__}, jax {jax.__version__}, {jax.devices()[0].device_kind}; object task, "
          f"{args.n_reward} reward particles, {config.num_reward_moves} moves/step, history {args.filled}/"
          f"{args.max_steps}, scheme {config.scheme}, coupling {learner.coupling}")

    one = filled_state(learner, task, jax.random.key(0), args.filled, args.max_steps)
    reference = NumpyLearner(task, learner, one)
    start = time.perf_counter()
    for t in range(args.numpy_steps):
        reference.step(t % task.num_states, t % task.num_actions, t % learner.vocabulary.num_utterances)
    numpy_rate = args.numpy_steps / (time.perf_counter() - start)

    step = jax.jit(jax.vmap(learner.step))
    rows = []
    for runs in (int(r) for r in args.runs.split(",")):
        states = jax.vmap(lambda k: filled_state(learner, task, k, args.filled, args.max_steps))(
            jax.random.split(jax.random.key(1), runs))
        keys = jax.random.split(jax.random.key(2), runs)
        x = jnp.arange(runs, dtype=jnp.int32) % task.num_states
        a = jnp.arange(runs, dtype=jnp.int32) % task.num_actions
        g = jnp.arange(runs, dtype=jnp.int32) % learner.vocabulary.num_utterances
        start = time.perf_counter()
        jax.block_until_ready(step(keys, states, x, a, g))
        compile_s = time.perf_counter() - start
        run_s = median_time(lambda k=keys, s=states, x=x, a=a, g=g: step(k, s, x, a, g), args.repeats)
        rows.append((runs, compile_s, run_s, runs / run_s))
    print()
    print("| runs | compile s | step s | seed-steps/s | x NumPy loop |")
    print("|---|---|---|---|---|")
    for runs, compile_s, run_s, rate in rows:
        print(f"| {runs} | {compile_s:.1f} | {run_s:.3f} | {rate:.1f} | {rate / numpy_rate:.0f}x |")
    print(f"\nNumPy loop: {numpy_rate:.2f} seed-steps/s ({args.numpy_steps} steps of one run)")



if __name__ == "__main__":
    main()
