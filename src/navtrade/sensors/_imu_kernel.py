"""The IMU increment error of one sample, compiled (numba, cached on disk): the one
implementation of the error model of :mod:`navtrade.sensors.imu`.

The strapdown loops (:mod:`navtrade._strapdown`, the ESKF's) call :func:`step_errors`
inline at every step, so the free INS never holds a (runs, steps, 3) error or draw
array; :func:`materialize` writes the same errors out for the consumers that need them
as arrays (lincov, tests).

An error model is the tuple ``(bias_step, scale, generators, slots, coef)``
(:meth:`navtrade.sensors.imu.IncrementErrors.kernel_args`), per triad t (0 gyro, 1 accel):

``bias_step`` (runs, 2, 3)
    turn-on bias times h;
``scale`` (runs, 2, 3, 3), or (0, 2, 3, 3) without scale factor and misalignment
    the error matrix E;
``generators`` (runs, sources) uintp
    the address of the ``bitgen_t`` (numpy's C interface) of each run's PCG64 bit generator
    of each noise source (:func:`navtrade.sensors.noise.bit_generators`:
    ``SeedSequence(seed, spawn_key=(stream, run))``);
``slots`` (2, 3) int
    the source of the uniform, white and Gauss-Markov term of a triad, -1 if absent;
``coef`` (2, 6)
    ``w h``, ``N sqrt(h)``, ``a = exp(-h/T)``, ``sigma sqrt(1 - a^2)``, ``sigma`` and ``h``.

The draws are made in the loop, through numpy's own bit generators (the C functions of
their ``bitgen_t``, numpy's documented interface for compiled code) and numba's port of numpy's ziggurat
(``random_standard_normal``): the numbers of ``Generator.random`` and
``Generator.standard_normal`` on the same generators, bit for bit
(``tests/unit/test_imu_errors.py``). Each source is drawn a block of :data:`BLOCK_STEPS`
steps at a time into a per-run scratch ``block`` (:func:`block_shape`), so the calls
into numpy stay out of the strapdown arithmetic; the steps of a run must be taken in
order, once (a tuple's generators are fresh from ``kernel_args``).

The operations and their order are those of the numpy model this replaced, so the
errors are equal to it bit for bit (the scale-factor term to rounding: a 3-term dot).
numba's disk cache of :mod:`navtrade._strapdown` checks that file only: after editing
this file, delete its ``__pycache__/_strapdown.*`` files.
"""

import numpy as np
from numba import njit, prange
from numba.core import cgutils, types
from numba.extending import intrinsic, register_jitable
from numba.np.random.distributions import random_standard_normal
from numba.np.random.generator_core import next_double

BLOCK_STEPS = 128
"""Steps drawn at a time per source: 128 x 3 doubles a source, well inside L1."""


def no_errors(runs: int) -> tuple[np.ndarray, ...]:
    """The error model of ``runs`` runs whose increments are already measured: all zero."""
    return (np.zeros((runs, 2, 3)), np.zeros((0, 2, 3, 3)), np.zeros((runs, 0), dtype=np.uintp),
            np.full((2, 3), -1, dtype=np.int64), np.zeros((2, 6)))


@register_jitable
def block_shape(errors) -> tuple[int, int, int]:
    """The shape of a run's scratch block of draws: (sources, BLOCK_STEPS, 3)."""
    return errors[2].shape[1], BLOCK_STEPS, 3


_BIT_GENERATOR = types.NumPyRandomBitGeneratorType("bit_generator")


@intrinsic
def _bit_generator(typingctx, address):
    """numba's view of a numpy bit generator (what unboxing a ``PCG64`` builds) from the
    address of its ``bitgen_t``: ``{void *state; next_uint64, next_uint32, next_double, next_raw}``
    (numpy/random/bitgen.h)."""

    def codegen(context, builder, signature, args):
        fields = builder.inttoptr(args[0], context.get_value_type(types.uintp).as_pointer())
        state, next_uint64, next_uint32, next_double_ = (builder.load(builder.gep(fields, [context.get_constant(types.intp, i)]))
                                                         for i in range(4))
        generator = cgutils.create_struct_proxy(_BIT_GENERATOR)(context, builder)
        generator.state_address, generator.state = state, state
        generator.fnptr_next_uint64, generator.fnptr_next_uint32, generator.fnptr_next_double = next_uint64, next_uint32, next_double_
        return generator._getvalue()

    return _BIT_GENERATOR(types.uintp), codegen


@njit(cache=True, inline="always")
def draw_block(errors, r, block):
    """The next :data:`BLOCK_STEPS` steps of every source of run ``r`` into ``block``."""
    generators, slots = errors[2], errors[3]
    for t in range(2):
        for term in range(3):
            source = slots[t, term]
            if source < 0:
                continue
            generator = _bit_generator(generators[r, source])
            for j in range(BLOCK_STEPS):
                for i in range(3):
                    if term == 0:  # the uniform term: Generator.random
                        block[source, j, i] = next_double(generator)
                    else:  # white noise and the Gauss-Markov drive: Generator.standard_normal
                        block[source, j, i] = random_standard_normal(generator)


@njit(cache=True, inline="always")
def sample_error(errors, r, k, t, ideal, gm_state, block, out):
    """Increment error of triad ``t`` of run ``r`` at step ``k`` into ``out`` (3,), from
    the draws in ``block`` (filled by :func:`draw_block` at the block's first step).

    ``ideal`` (3,) is the ideal increment (the scale-factor term acts on it); ``gm_state``
    (2, 3) carries the Gauss-Markov biases from step ``k - 1`` (any values at ``k = 0``).
    """
    bias_step, scale, _, slots, coef = errors
    uniform, white, gm = slots[t, 0], slots[t, 1], slots[t, 2]
    j = k % BLOCK_STEPS
    for i in range(3):
        e = bias_step[r, t, i]
        if uniform >= 0:
            e += coef[t, 0] * block[uniform, j, i]
        if white >= 0:
            e += coef[t, 1] * block[white, j, i]
        if gm >= 0:
            if k == 0:  # stationary start: g[0] ~ N(0, sigma^2)
                g = coef[t, 4] * block[gm, j, i]
            else:
                g = coef[t, 2] * gm_state[t, i] + coef[t, 3] * block[gm, j, i]
            gm_state[t, i] = g
            e += coef[t, 5] * g
        out[i] = e
    if scale.shape[0] > 0:
        for i in range(3):
            out[i] += scale[r, t, i, 0] * ideal[0] + scale[r, t, i, 1] * ideal[1] + scale[r, t, i, 2] * ideal[2]


@njit(cache=True, inline="always")
def step_errors(errors, r, k, ideal_theta, ideal_v, gm_state, block, e_theta, e_v):
    """Gyro and accelerometer errors of run ``r`` at step ``k`` into ``e_theta``, ``e_v``
    (drawing the next block first where ``k`` starts one)."""
    if k % BLOCK_STEPS == 0:
        draw_block(errors, r, block)
    sample_error(errors, r, k, 0, ideal_theta, gm_state, block, e_theta)
    sample_error(errors, r, k, 1, ideal_v, gm_state, block, e_v)


@njit(cache=True, parallel=True)
def materialize(errors, ideal_theta, ideal_v):
    """Gyro and accelerometer errors (runs, steps, 3) of the model along ideal increments
    ``ideal_theta``, ``ideal_v`` (1 or runs, steps, 3)."""
    runs, steps = errors[0].shape[0], ideal_theta.shape[1]
    gyro, accel = np.empty((runs, steps, 3)), np.empty((runs, steps, 3))
    for r in prange(runs):
        b = np.int64(r) if ideal_theta.shape[0] > 1 else np.int64(0)  # one type: a prange index may be unsigned
        gm_state, scratch = np.zeros((2, 3)), np.empty(block_shape(errors))
        for k in range(steps):
            step_errors(errors, r, k, ideal_theta[b, k], ideal_v[b, k], gm_state, scratch, gyro[r, k], accel[r, k])
    return gyro, accel
