"""``verify.split_across``: a batch split across CPU devices gives the rows one device gives,
with no communication between the devices where the batch splits evenly (a subprocess: the
devices are set at its start)."""

import subprocess
import sys

SCRIPT = r"""
import jax
jax.config.update("jax_num_cpu_devices", 2)
import jax.numpy as jnp
import numpy as np
from mjxplan import verify

devices = jax.devices("cpu")
assert len(devices) == 2, devices
one = jax.vmap(lambda a, x, key: a * jnp.sin(x) + jax.random.uniform(key, x.shape),
               in_axes=(None, 0, 0))
split = jax.jit(verify.split_across(devices, one, (False, True, True)))
for rows in (5, 6, 1):                       # odd batches are padded, then cut back
    x = np.arange(rows * 3, dtype=np.float32).reshape(rows, 3)
    keys = jax.random.split(jax.random.key(rows), rows)
    args = verify.replicated(devices, (np.float32(2.0), x, keys))
    got = np.asarray(split(*args))
    want = np.asarray(jax.jit(one)(np.float32(2.0), x, keys))
    assert got.shape == (rows, 3), got.shape
    assert np.array_equal(got, want), (got, want)
x = np.ones((6, 3), np.float32)                # split evenly: nothing crosses devices
keys = jax.random.split(jax.random.key(0), 6)
hlo = split.lower(*verify.replicated(devices, (np.float32(2.0), x, keys))).compile().as_text()
for op in ("all-gather", "all-reduce", "all-to-all", "collective-permute"):
    assert op not in hlo, op
print("ok")
"""


def test_split_across_two_cpu_devices_matches_one():
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-2000:]
