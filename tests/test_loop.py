"""The loop's batch form (hipjax.loop.simulate_exiting) against its
one-subject form (hipjax.loop.run), on a made-up step whose force has a
second, larger bump after the stop rule has fired: each subject's results
must be those it gets alone, however long the rest of its batch runs."""

import jax
import jax.numpy as jnp
import numpy as np

from hipjax import loop
from hipjax.records import StepConfig


class TwoBumps:
    """A step of loop's interface: the state is the step count; the force is
    a bump of height a at step 20 and one of height b at step t2; the
    compression is the force / 1000; the stop rule's own part (settled) is
    True unless `holds`."""

    def __init__(self, p, _, cfg):
        self.p, self.cfg = p, cfg

    def _obs(self, i):
        def bump(center, height):
            return height * jnp.exp(-0.5 * ((i - center) / 4.0) ** 2)
        f = bump(20.0, self.p["a"]) + bump(self.p["t2"], self.p["b"])
        return loop.Observation(f, f / 1000.0, f, None, None)

    def init(self):
        i = jnp.zeros_like(self.p["a"])
        return i, self._obs(i)

    def step(self, i):
        return i + 1.0

    def observe(self, i):
        return self._obs(i)

    def past_static(self, r):
        return jnp.ones_like(r.peak_N, dtype=bool)

    def settled(self, i, r):
        return ~self.p["holds"]

    def bottomed_out(self, max_pad):
        return jnp.zeros_like(max_pad, dtype=bool)


def test_a_subject_s_results_stop_where_it_unloads_whatever_its_batch():
    # Subject 0 unloads after its first bump (the check after block 1) and
    # has a higher bump at step 200; subject 1 never settles, so the batch
    # runs all 512 steps. Alone, subject 0 stops after its first block: peak 1.
    cfg = StepConfig(dt=1.0, n_steps=512, refine_peak=False)
    p = {"a": jnp.array([1.0, 1.0]), "b": jnp.array([5.0, 5.0]),
         "t2": jnp.array([200.0, 200.0]), "holds": jnp.array([False, True])}
    batch = loop.simulate_exiting(p, cfg, None, 1.0, 512, make=TwoBumps)
    alone = [loop.run(TwoBumps(jax.tree.map(lambda x: x[i], p), None,
                               loop.Timed(cfg, 1.0, jnp.asarray(512))), cfg)
             for i in range(2)]
    for field in ("peak_force_N", "time_to_peak_s", "max_compression_m", "peak_reached"):
        np.testing.assert_array_equal(getattr(batch, field),
                                      [getattr(a, field) for a in alone], err_msg=field)
    assert float(batch.peak_force_N[0]) == 1.0 and float(batch.peak_force_N[1]) > 4.9
