"""What a command sets up before JAX starts: CPU devices, ``jax.distributed``, the compilation cache."""

from __future__ import annotations

import os

from birl_jax.cli.options import UsageError

__all__ = ["start_distributed", "use_compilation_cache", "use_cpu_devices"]


def use_cpu_devices(count: int | None) -> None:
    """Split the CPU into ``count`` JAX devices (default: one per core this process may use), before JAX starts.

    Independent runs then go in parallel, one per core (XLA's own threading
    does little for the learner's many small operations; measured 1.6x on 2
    cores). Results do not depend on it (a run's bits are the same on any number
    of devices). Left alone where ``XLA_FLAGS`` or ``JAX_NUM_CPU_DEVICES`` set
    the count, or where JAX has already started in this process.
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "") or \
            "JAX_NUM_CPU_DEVICES" in os.environ:
        return
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", count or len(os.sched_getaffinity(0)))
    except RuntimeError:
        if count is not None and count != jax.local_device_count("cpu"):
            raise UsageError(f"--cpu-devices: JAX has already started in this process with "
                             f"{jax.local_device_count('cpu')} CPU devices") from None


def start_distributed(args) -> None:
    """``jax.distributed.initialize`` from the flags (or the cluster's environment with --distributed)."""
    explicit = [args.coordinator, args.num_processes, args.process_id]
    if not args.distributed and all(value is None for value in explicit):
        return
    if not args.distributed and any(value is None for value in explicit):
        raise UsageError("--coordinator, --num-processes and --process-id: give all three "
                         "(or --distributed to read them from the cluster's environment)")
    import jax

    jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                               process_id=args.process_id)


def use_compilation_cache() -> None:
    """JAX's persistent compilation cache (unless ``JAX_COMPILATION_CACHE_DIR`` names one), so that a person's
    second teaching session starts in seconds: ``$XDG_CACHE_HOME/birl_jax/jax`` (``~/.cache``)."""
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    jax.config.update("jax_compilation_cache_dir", os.path.join(base, "birl_jax", "jax"))
