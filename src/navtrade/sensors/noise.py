"""The one source of randomness: a generator per (noise source, run).

``SeedSequence(seed, spawn_key=(stream, run))`` makes run ``r``'s draws depend only
on the seed, the source and ``r``: batches of runs can be split, reordered or
distributed without changing a single number, and every sweep cell sees the same
draws (common random numbers, which makes differences between cells less noisy).
"""

import ctypes
import functools
import os
from collections.abc import Sequence

import numpy as np

from navtrade import _threads
from navtrade._cache import cached

STREAMS = {
    "imu_bias": 0,
    "gyro_uniform": 1,
    "accel_uniform": 2,
    "gyro_white": 3,
    "accel_white": 4,
    "vo": 5,
    "baro": 6,
    "sm": 7,
    "sm_outlier": 8,
    "sm_phase": 9,
    "gyro_bias_gm": 10,
    "accel_bias_gm": 11,
    "imu_scale": 12,
    "vo_scale": 13,
    "vo_heading": 14,
    "sm_image": 15,
}


def _pcg64(seed: int, stream: str, *key: int) -> np.random.PCG64:
    """The bit generator of ``SeedSequence(seed, spawn_key=(stream, *key))``: the one seeding."""
    return np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(STREAMS[stream], *key)))


def generator(seed: int, stream: str, run: int) -> np.random.Generator:
    """The generator of one noise source in one Monte Carlo run."""
    return np.random.Generator(_pcg64(seed, stream, run))


def epoch_generator(seed: int, stream: str, run: int, epoch: int) -> np.random.Generator:
    """The generator of one noise source in one run at one epoch (SM images: the draws
    of a view depend on the seed, the run and the fix number, not on the other fixes)."""
    return np.random.Generator(_pcg64(seed, stream, run, epoch))


class _GeneratorAddresses(bytearray):
    """The bytes of an address array, holding the generators the addresses point into."""

    generators: list[np.random.PCG64]


def bit_generators(seed: int, streams: Sequence[str], runs: Sequence[int]) -> np.ndarray:
    """Fresh numpy PCG64 bit generators of ``streams`` x ``runs`` (the seeding of
    :func:`generator`) for the compiled loops, which draw from them through numpy's C
    functions (:mod:`navtrade.sensors._imu_kernel`).

    Returns
    -------
    ndarray, shape (runs, streams), uintp: the address of each generator's ``bitgen_t``
    (numpy's C interface of a bit generator: its state and its ``next_*`` functions). The
    array's buffer holds the generators, so an address is valid while the array, or any
    view of it, lives.
    """
    generators = [_pcg64(seed, stream, int(run)) for run in runs for stream in streams]
    holder = _GeneratorAddresses(len(generators) * np.dtype(np.uintp).itemsize)
    holder.generators = generators
    addresses = np.frombuffer(holder, dtype=np.uintp).reshape(len(runs), len(streams))
    pointer = _capsule_pointer()
    addresses.flat[:] = [pointer(g.capsule, b"BitGenerator") for g in generators]
    return addresses


@functools.cache
def _capsule_pointer():
    get = ctypes.pythonapi.PyCapsule_GetPointer  # ~0.6 us; the .ctypes interface costs ~8 us a generator
    get.restype, get.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    return get


def fill(seed: int, stream: str, runs: Sequence[int], out: np.ndarray, kind: str = "uniform") -> np.ndarray:
    """Write run ``runs[i]``'s draws into ``out[i]`` (C-contiguous), uncached; returns ``out``.

    ``kind`` is ``uniform`` (on [0, 1), the paper's rand) or ``normal`` (N(0, 1)). Fills of
    several runs are shared by a thread per core: the generators release the GIL while they
    draw, and each run has its own generator, so the numbers do not depend on the threads.
    """
    if kind not in ("uniform", "normal"):
        raise ValueError(f"kind {kind!r}: must be uniform or normal")

    def fill_runs(part: range) -> None:
        for i in part:  # one generator per run keeps runs split-independent
            g = generator(seed, stream, int(runs[i]))
            if kind == "uniform":
                g.random(out=out[i])
            else:
                g.standard_normal(out=out[i])

    workers = min(os.cpu_count() or 1, len(runs))
    if workers < 2 or out.size < _THREADED_DRAWS:
        fill_runs(range(len(runs)))
        return out
    bounds = np.linspace(0, len(runs), workers + 1).astype(int)
    list(_threads.pool().map(fill_runs, [range(a, b) for a, b in zip(bounds[:-1], bounds[1:])]))
    return out


_THREADED_DRAWS = 20_000  # below it handing the work to the threads costs more than it saves


_ADVANCED_DRAW_COST = 800
"""What an index drawn through ``PCG64.advance`` costs, in draws of a fill: ~2 us for the
advance and the draw of its row, against ~2.6 ns a draw (this machine)."""


def draw_at(
    seed: int,
    stream: str,
    runs: Sequence[int],
    indices: np.ndarray,
    shape: tuple[int, int],
    kind: str = "uniform",
    shared: bool = True,
) -> np.ndarray:
    """The draws of the per-sample stream ``draw(seed, stream, runs, shape, kind)`` (shape
    (samples, width)) at the sample ``indices``: (fixes,) shared by the runs or (runs,
    fixes) per run, -1 read as 0; returns (runs, fixes, width).

    ``shared``: the whole stream is drawn and cached (sweep cells that differ in the
    indices read it again). Otherwise, for uniform draws whose indices cost less that way
    than the whole stream (:data:`_ADVANCED_DRAW_COST` draws an index), only those are
    drawn: a uniform double
    is one 64-bit output of PCG64, so each run's generator is advanced (``PCG64.advance``)
    over the draws in between, and the numbers are the stream's, bit for bit (a normal
    draw takes a varying count of outputs).
    """
    samples, width = shape
    at = np.maximum(indices, 0)
    if shared or kind != "uniform" or at.shape[-1] * _ADVANCED_DRAW_COST >= samples * width:
        stream_draws = draw(seed, stream, runs, shape, kind)
        return stream_draws[:, at] if at.ndim == 1 else np.take_along_axis(stream_draws, at[..., None], axis=1)
    out = np.empty((len(runs), at.shape[-1], width))
    increasing = at.ndim == 1 and bool(np.all(np.diff(at) > 0))  # aligned fixes: drawn in place
    for i, run in enumerate(runs):
        bits = _pcg64(seed, stream, int(run))
        uniform = np.random.Generator(bits).random
        wanted, where = (at, None) if increasing else np.unique(at if at.ndim == 1 else at[i], return_inverse=True)
        drawn = out[i] if increasing else np.empty((len(wanted), width))
        position = 0  # draws taken so far
        for j, sample in enumerate(wanted.tolist()):
            bits.advance(sample * width - position)
            uniform(out=drawn[j])
            position = (sample + 1) * width
        if not increasing:
            out[i] = drawn[where]
    return out


@cached(max_bytes=256 * 2**20, per_run=True)
def draw(
    seed: int,
    stream: str,
    runs: Sequence[int],
    shape: tuple[int, ...],
    kind: str = "uniform",
) -> np.ndarray:
    """Stacked draws of shape ``(len(runs), *shape)``, read-only (cached: sweep cells share them).

    ``kind``: see :func:`fill`.
    """
    out = np.empty((len(runs), *shape))
    fill(seed, stream, runs, out.reshape(len(runs), int(np.prod(shape))), kind)
    return out
