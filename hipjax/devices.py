"""Large batches: fixed-size chunks (memory independent of the cohort size,
one compilation), each sharded over all local devices along the subject axis.

On CPU, several devices come from
    XLA_FLAGS=--xla_force_host_platform_device_count=N
set before JAX starts (`hipjax.devices.use_all_cores()` does it for a fresh
process). Across hosts, start every process with jax.distributed.initialize();
each takes its own slice of the cohort (`process_slice`).
"""

import os
import sys
import time

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hipjax import model
from hipjax.newmark import ModelInputs

DEFAULT_CHUNK = 4096  # subjects per device per call: stays in cache on CPU


def use_all_cores(n=None):
    """Ask XLA for one CPU device per core. Only works before JAX initialises
    its backend; returns whether the setting took effect."""
    n = n or os.cpu_count() or 1
    flag = f"--xla_force_host_platform_device_count={n}"
    if "jax" in sys.modules and jax._src.xla_bridge.backends_are_initialized():
        return jax.local_device_count() >= n
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()
    return True


def initialize_distributed(coordinator_address, num_processes, process_id):
    """Join a multi-process run (one call per process, before any computation).
    On CPU the cross-process gather uses gloo collectives."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator_address,
                               num_processes=num_processes, process_id=process_id)


def process_slice(n):
    """(start, stop) of this process's share of n subjects (multi-host)."""
    k, i = jax.process_count(), jax.process_index()
    per = -(-n // k)
    return min(i * per, n), min((i + 1) * per, n)


def _pad(inputs, size):
    n = inputs.effective_mass_kg.shape[0]
    if n == size:
        return inputs
    # Pad by repeating the first subject: a valid subject, results discarded.
    return ModelInputs(*(np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[:1], size - n)])
                         for x in inputs))


def simulate_chunked(inputs: ModelInputs, cfg, *, chunk_size=DEFAULT_CHUNK, devices=None,
                     progress=None, fields=("peak_force_N", "time_to_peak_s",
                                            "max_compression_m", "peak_reached")):
    """Results (numpy arrays) for any number of subjects, chunk by chunk.

    Each call holds chunk_size subjects per device; the last chunk is padded
    so that one compilation serves every chunk. progress: None (on a terminal
    only), True or False.
    """
    devices = list(devices or jax.local_devices())
    inputs = ModelInputs(*(np.asarray(x) for x in inputs))
    show = sys.stderr.isatty() if progress is None else progress
    if jax.process_count() > 1:
        return _distributed(inputs, cfg, chunk_size, show, fields)
    return _local(inputs, cfg, chunk_size, devices, show, fields)


def _local(inputs, cfg, chunk_size, devices, show, fields):
    mesh = Mesh(np.array(devices), ("subjects",))
    sharding = NamedSharding(mesh, PartitionSpec("subjects"))
    n = inputs.effective_mass_kg.shape[0]
    per_call = chunk_size * len(devices)
    out = {f: [] for f in fields}
    t0 = time.perf_counter()
    for start in range(0, n, per_call):
        stop = min(start + per_call, n)
        chunk = _pad(ModelInputs(*(x[start:stop] for x in inputs)), per_call)
        chunk = jax.device_put(chunk, sharding)
        res = model.simulate_batch(chunk, cfg)
        for f in fields:
            out[f].append(np.asarray(getattr(res, f))[: stop - start])
        if show:
            rate = stop / (time.perf_counter() - t0)
            print(f"\r{stop:,}/{n:,} subjects  {rate:,.0f}/s", end="", file=sys.stderr, flush=True)
    if show:
        print(file=sys.stderr)
    return {f: np.concatenate(v) for f, v in out.items()}


def _distributed(inputs, cfg, chunk_size, show, fields):
    """Each process simulates its slice; the slices are gathered to all."""
    from jax.experimental import multihost_utils

    n = inputs.effective_mass_kg.shape[0]
    start, stop = process_slice(n)
    per = -(-n // jax.process_count())
    mine = ModelInputs(*(x[start:stop] for x in inputs))
    local = _local(mine, cfg, chunk_size, jax.local_devices(), show, fields) \
        if stop > start else {f: np.zeros(0) for f in fields}
    out = {}
    for f in fields:
        padded = np.full(per, np.nan)
        padded[: stop - start] = local[f]
        gathered = np.asarray(multihost_utils.process_allgather(padded, tiled=True))
        keep = np.concatenate([np.arange(i * per, min((i + 1) * per, n))
                               for i in range(jax.process_count())]) if n else np.zeros(0, int)
        out[f] = gathered[keep].astype(bool) if f == "peak_reached" else gathered[keep]
    return out
