"""JAX's persistent compilation cache for the `jaxfield` command and the experiments.

A fresh process pays XLA's compilation of `evaluate` / `rollout` (seconds on a
CPU) before its first answer. With the persistent cache on, the compiled
executables are written to disk and a later process that compiles the same
program (same field shapes, same static arguments) loads them instead.

Location, in order: the `path` argument; the environment variable
`JAXFIELD_CACHE_DIR`; `$XDG_CACHE_HOME/jaxfield/jax`; `~/.cache/jaxfield/jax`.
Opt out with `JAXFIELD_NO_CACHE=1` (or `jaxfield --no-cache ...`). A cache
directory that the user already gave JAX (`JAX_COMPILATION_CACHE_DIR`, or
`jax.config.update("jax_compilation_cache_dir", ...)`) is kept as it is.

The library itself never turns the cache on: importing `jaxfield` changes no
global JAX setting. The command line runs each command inside
`compilation_cache()` (which puts JAX's settings back afterwards, so calling
`jaxfield.cli.main` from Python leaves no global state behind); scripts in
`experiments/` may call `enable_compilation_cache` for the whole process.

The cache stores programs by their exact array shapes, and a new map's packed
arrays rarely land in the same buckets as an earlier map's. So the command line
pads the field it loads (`jaxfield._field.pack.shared_shapes`) to sizes recorded in the cache
directory (`shapes.json`): the smallest recorded sizes that hold the field, or,
when none do, the field's own sizes with headroom (`headroom`: twice the cell and
grid rows, four more face slots, ...), which are then recorded. A later map of up
to twice the cells then runs the programs compiled for the first one, loaded
from disk. The cost: padded cells only take memory, but the extra face slots
and candidate columns make evaluation with location up to ~2x slower (office
map, 10^6 points: 1.97x; 1.21x without the extra face slots), so the command
line pads only for commands whose work is small next to a compile
(`cli._shared`).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

__all__ = ["cache_dir", "compilation_cache", "enable_compilation_cache"]

#: environment variables read here
ENV_DIR = "JAXFIELD_CACHE_DIR"
ENV_OFF = "JAXFIELD_NO_CACHE"


def truthy(value: str | None) -> bool:
    """Whether an environment variable's value turns its switch on (set, and not
    empty, 0, false, no or off)."""
    return value is not None and value.strip().lower() not in ("", "0", "false", "no", "off")


def cache_dir(path: str | os.PathLike | None = None) -> Path:
    """The directory `enable_compilation_cache(path)` would use (not created here).

    `path`, else `$JAXFIELD_CACHE_DIR`, else `$XDG_CACHE_HOME/jaxfield/jax`, else
    `~/.cache/jaxfield/jax`.
    """
    if path is not None:
        return Path(path).expanduser()
    env = os.environ.get(ENV_DIR)
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxfield" / "jax"


def enable_compilation_cache(path: str | os.PathLike | None = None, *,
                             disable: bool = False) -> Path | None:
    """Turn on JAX's persistent compilation cache; returns its directory, or None if off.

    Args:
        path: the cache directory (default: see `cache_dir`). Created if missing.
        disable: do nothing and return None (the `--no-cache` flag). The environment
            variable `JAXFIELD_NO_CACHE=1` has the same effect.

    Every compilation is stored, whatever its compile time or size
    (`jax_persistent_cache_min_compile_time_secs = 0`,
    `jax_persistent_cache_min_entry_size_bytes = 0`): the default threshold of 1 s
    would skip the many sub-second compilations that together make up most of a
    first query. Call it before the first compilation of the process; a directory
    JAX was already given is kept (and returned). A directory that cannot be created
    leaves the cache off (returns None) rather than failing the command.
    """
    if disable or truthy(os.environ.get(ENV_OFF)):
        return None
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current and path is None:
        target = Path(current)
    else:
        target = cache_dir(path)
        try:
            target.mkdir(parents=True, exist_ok=True)
        except OSError:
            return None
        jax.config.update("jax_compilation_cache_dir", str(target))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return target


_KEYS = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
         "jax_persistent_cache_min_entry_size_bytes")


@contextmanager
def compilation_cache(path: str | os.PathLike | None = None, *, disable: bool = False):
    """`enable_compilation_cache(path, disable=disable)` for the duration of a `with` block.

    Yields the cache directory (or None if off). On exit JAX's cache settings are
    restored and, if they changed, JAX's in-memory handle on the cache is reset,
    so compilations after the block are stored only where they were before.
    """
    import jax

    before = {k: getattr(jax.config, k) for k in _KEYS}
    target = enable_compilation_cache(path, disable=disable)
    try:
        yield target
    finally:
        if target is not None and any(getattr(jax.config, k) != v for k, v in before.items()):
            from jax.experimental.compilation_cache import compilation_cache as cc

            for k, v in before.items():
                jax.config.update(k, v)
            cc.reset_cache()

