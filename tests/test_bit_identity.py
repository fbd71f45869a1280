"""Sweeps give the same bits as the recorded fixtures: refactors must not move a number.

Each case is a ``birl-jax sweep`` command line covering one path of the learner
(scheme, coupling, mixture prior). Its ``metrics.npz`` is recorded by running
this file::

    python tests/test_bit_identity.py record

History of the fixtures: first recorded with commit 23dee14 (the one-closure
learner); the learner package reproduced them bit for bit. The performance
work then changed the arithmetic on purpose, not the model or the sampler
(the mixture summed into the emissions before the per-slot products, the
metrics warm-started and solved to tolerances, the object task's mean reward
from its marginals, sums over the action axis unrolled), so the fixtures were
re-recorded after it; see benchmarks/README.md. They were re-recorded once more
when the features became time-major and the tables were scored from
per-utterance sums (sums taken in another order), and rejected proposals began
to be kept in free slots for reuse (which free slot a move writes changed).
The inference work (issue 10) changed the model's defaults on purpose and so
the numbers: reward slots scored by their likelihood marginalised over the
pure profiles, a tenth of the reward proposals drawn from the prior, each
profile's table plug-in computed in log space, 8 Metropolis-Hastings sweeps
over the tables per step instead of 2, and the profile prior carried in the
state (a normalised log prior where a constant 1/8 was), so the
fixtures were recorded again. Issue 11 made the collapsed scoring of the reward
slots the default (the unknown words summed out of each slot's likelihood), which
changes the numbers of ``object4_pairs``; all six were recorded again then, on
the machine of that session (the other five paths are unchanged). The
``heard_distinguishable_*`` metrics were added to the six fixtures later, after
every array already in them had come back bit-identical.

Bit identity holds for one platform: XLA compiles for the host CPU and JAX's
version fixes its random streams and lowering. The fixture stores both; on
another platform the comparison is skipped with the command to re-record.
"""

import hashlib
import json
import os
import platform
import sys

import numpy as np
import pytest

HERE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "bit_identity")
COMMON = ["--seed", "0", "--batch-runs", "2", "--chunk-runs", "4"]
CASES = {
    # The case: the 4 x 4 object task, 2 profiles x 2 strategies x 4 runs x 60 steps (pure prior,
    # history scheme, profile-table pairs).
    "object4_pairs": ["--task", "object_collecting", "--size", "4", "--profiles", "3,5", "--strategies",
                      "active,random", "--runs", "4", "--steps", "60", "--n-reward", "50"],
    # The joint coupling on a chain task (tables enumerated).
    "chain_joint": ["--task", "chain", "--n-unknown", "2", "--coupling", "joint", "--profiles", "3,5",
                    "--strategies", "active", "--runs", "4", "--steps", "40", "--n-reward", "40"],
    # Separate filters: the Dirichlet prior with mean plug-ins, then pure profiles with MAP plug-ins.
    "object3_dirichlet": ["--task", "object_collecting", "--size", "3", "--n-classes", "2", "--mixture-prior",
                          "dirichlet", "--n-mixture", "24", "--n-tables", "24", "--n-unknown", "3", "--profiles",
                          "5", "--strategies", "active", "--runs", "4", "--steps", "25", "--n-reward", "30"],
    "object3_map": ["--task", "object_collecting", "--size", "3", "--n-classes", "2", "--coupling", "map",
                    "--n-tables", "24", "--n-unknown", "3", "--profiles", "2", "--strategies", "random",
                    "--runs", "4", "--steps", "25", "--n-reward", "30"],
    # The paper's Table II scheme, with Dirichlet mixtures (jittered after resampling) and with pure ones.
    "object3_table2": ["--task", "object_collecting", "--size", "3", "--n-classes", "2", "--scheme", "table2",
                       "--mixture-prior", "dirichlet", "--n-mixture", "24", "--n-tables", "24", "--n-unknown",
                       "3", "--profiles", "3", "--strategies", "active", "--runs", "4", "--steps", "25",
                       "--n-reward", "30"],
    "chain_table2_pure": ["--task", "chain", "--scheme", "table2", "--n-tables", "24", "--n-unknown", "2",
                          "--profiles", "6", "--strategies", "random", "--runs", "4", "--steps", "30",
                          "--n-reward", "30", "--reward-moves", "0"],
}


def platform_fingerprint() -> dict:
    """What the bits depend on besides the code: JAX's version and the CPU XLA compiles for."""
    import jax
    import jaxlib

    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = line.split(":", 1)[1]
                    break
    except OSError:
        pass
    simd = sorted(f for f in flags.split() if f.startswith(("avx", "fma", "sse4", "amx")))
    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "machine": platform.machine(),
            "simd": hashlib.sha256(" ".join(simd).encode()).hexdigest()[:16]}


def _sweep(name: str, out: str) -> dict[str, np.ndarray]:
    from birl_jax.cli import main

    assert main(["sweep", *CASES[name], *COMMON, "--out", out]) == 0
    with np.load(os.path.join(out, "metrics.npz")) as data:
        return dict(data)


@pytest.mark.parametrize("name", sorted(CASES))
def test_sweep_is_bit_identical_to_the_recorded_fixture(name, tmp_path):
    """Each case also checks, on any platform, that its scheme runs with every metric finite at every step
    (the object task under the history scheme with pure and Dirichlet priors and under table2)."""
    got = _sweep(name, str(tmp_path / name))
    for metric, values in got.items():
        assert np.all(np.isfinite(values)), f"{name}: {metric}"
    with open(os.path.join(HERE, "platform.json")) as f:
        recorded = json.load(f)
    here = platform_fingerprint()
    if recorded != here:
        pytest.skip(f"the fixture was recorded on {recorded}, this is {here}: bits differ between platforms; "
                    "re-record with the commit named in this file's docstring: python tests/test_bit_identity.py record")
    with np.load(os.path.join(HERE, f"{name}.npz")) as expected:
        assert sorted(expected.files) == sorted(got)
        for metric in expected.files:
            np.testing.assert_array_equal(got[metric], expected[metric], err_msg=f"{name}: {metric}")


if __name__ == "__main__":  # python tests/test_bit_identity.py record [NAME ...]
    import tempfile

    os.environ.setdefault("JAX_NUM_CPU_DEVICES", "1")  # as in the tests (tests/conftest.py)

    if sys.argv[1:2] != ["record"]:
        sys.exit("usage: python tests/test_bit_identity.py record [NAME ...]")
    os.makedirs(HERE, exist_ok=True)
    with open(os.path.join(HERE, "platform.json"), "w") as f:
        json.dump(platform_fingerprint(), f, indent=1)
    for name in sys.argv[2:] or sorted(CASES):
        with tempfile.TemporaryDirectory() as tmp:
            metrics = _sweep(name, os.path.join(tmp, name))
        np.savez_compressed(os.path.join(HERE, f"{name}.npz"), **metrics)
        print(f"recorded {name}: {', '.join(f'{k}{list(v.shape)}' for k, v in metrics.items())}")
