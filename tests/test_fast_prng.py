"""The unrolled threefry lowering (private JAX API, with a fallback) gives JAX's own random bits."""
import json
import subprocess
import sys

import numpy as np

DRAW = ("import jax, json; f = jax.jit(lambda k: (jax.random.normal(jax.random.fold_in(k, 3), (64,)), "
        "jax.random.split(k, 5))); n, s = f(jax.random.PRNGKey(7)); "
        "print(json.dumps([n.tolist(), s.tolist()]))")


def _draw(prelude: str):
    out = subprocess.run([sys.executable, "-c", prelude + DRAW], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_unrolled_threefry_gives_the_default_lowerings_bits():
    default = _draw("")  # jax alone: its own (rolled) lowering
    unrolled = _draw("import hrljax, hrljax._fast_prng as p; assert p.UNROLLED_THREEFRY; ")
    np.testing.assert_array_equal(np.asarray(default[0], np.float32), np.asarray(unrolled[0], np.float32))
    assert default[1] == unrolled[1]
