"""A straightforward per-step numpy implementation of one Monte Carlo run, per model.

What a navigation engineer writes first, and what ``bench/bench_ins.py`` divides by:
one run at a time, one IMU step at a time, on 3-vectors and small matrices. The IMU
errors are computed from the run's raw noise draws (the same generators as the package:
``IncrementErrors``; vectorized over the steps), the INS integrates them, and each
filter is a textbook Kalman filter of its own that predicts its state and covariance
at every output sample (every IMU step for the ESKF) and updates at its fixes. The
measurement draws are the package's (the same numbers), so every output equals the
package's to rounding: :func:`run` returns the fused position errors, which the bench
compares.

Deliberately generous to the reference (its cost is a lower bound): the ESKF's Phi and
Qd per IMU step (``eskf.discretize`` about the truth, as the package linearizes) are
computed before the clock starts, so the timed loop pays only ``P = Phi P Phi' + Qd``,
the updates and the injection. Flat-earth mechanizations only.
"""

import time

import numpy as np

from navtrade.experiments import montecarlo as mc
from navtrade.fusion import eskf, kalman, models
from navtrade.sensors import imu as imu_model
from navtrade.sensors import noise
from navtrade.sensors import scene_matching, visual_odometry

G_N_MPS2 = np.array([0.0, 0.0, 9.80665])


def rotation(rotvec):
    """Rodrigues' formula for one rotation vector (rad) -> (3, 3)."""
    angle = np.linalg.norm(rotvec)
    K = np.array([[0.0, -rotvec[2], rotvec[1]], [rotvec[2], 0.0, -rotvec[0]], [-rotvec[1], rotvec[0], 0.0]])
    if angle < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(angle) / angle * K + (1.0 - np.cos(angle)) / angle**2 * K @ K


def ins_step(mechanization, C, v, p, dtheta, dv, h):
    """One strapdown step of the package's flat-earth mechanizations: new (C, v, p); v in the
    mechanization's velocity frame (kinematic: body), p NED."""
    if mechanization == "kinematic":
        C_next = C @ rotation(dtheta)
        v_next = v + dv
        return C_next, v_next, p + 0.5 * h * (C @ v + C_next @ v_next)
    v_next = v + C @ rotation(0.5 * dtheta) @ dv + G_N_MPS2 * h
    return C @ rotation(dtheta), v_next, p + 0.5 * h * (v + v_next)


def ins_run(mechanization, C0, v0, p0, dtheta, dv, h):
    """One run of the INS on measured increments (steps, 3): positions (steps + 1, 3), m, NED."""
    C, v, p = C0.copy(), v0.copy(), p0.copy()
    out = [p.copy()]
    for k in range(len(dtheta)):
        C, v, p = ins_step(mechanization, C, v, p, dtheta[k], dv[k], h)
        out.append(p.copy())
    return np.array(out)


def raw_draws(errors, run, steps):
    """Each noise source's draws of run ``errors.run_indices[run]``, (sources, steps, 3), drawn
    by numpy from the run's generators: uniform for a triad's first term, normal for the others."""
    uniform = set(errors.slots[:, 0].tolist())
    out = np.empty((len(errors.streams), steps, 3))
    for source, stream in enumerate(errors.streams):
        g = noise.generator(errors.seed, stream, int(errors.run_indices[run]))
        out[source] = g.random((steps, 3)) if source in uniform else g.standard_normal((steps, 3))
    return out


def imu_errors(errors, draws, run, ideal_theta, ideal_v):
    """The IMU increment errors of one run (sensors/imu.py's model) from its raw draws
    (:func:`raw_draws`), vectorized over its steps (only a Gauss-Markov bias needs a loop):
    gyro and accelerometer (steps, 3), rad, m/s."""
    out = []
    for t, ideal in enumerate((ideal_theta, ideal_v)):
        uniform, white, gm_slot = errors.slots[t]
        w_h, n_sqrt_h, a, drive, sigma, h = errors.coef[t]
        e = np.broadcast_to(errors.bias_step[run, t], ideal.shape).copy()
        if uniform >= 0:
            e += w_h * draws[uniform]
        if white >= 0:
            e += n_sqrt_h * draws[white]
        if gm_slot >= 0:
            n = draws[gm_slot]
            g = sigma * n[0]
            for k in range(len(n)):
                g = g if k == 0 else a * g + drive * n[k]
                e[k] += h * g
        if errors.scale.shape[0]:
            e += ideal @ errors.scale[run, t].T
        out.append(e)
    return out[0], out[1]


def axis_filter(spec, step_s, errors, fixes, epochs):
    """A textbook Kalman filter on one axis of an open-loop error: predict at every output
    sample, update at the epochs (sample indices) on ``z = error - fix``; returns
    ``errors - estimate`` (samples,)."""
    F, Qc = spec.continuous()
    Phi, Qd = kalman.van_loan(F, Qc, step_s)
    H, R = np.eye(1, spec.order), np.array([[spec.r_m2]])
    x, P = np.zeros(spec.order), np.diag(spec.p0)
    out = np.empty_like(errors)
    out[0] = errors[0]
    fix_at = dict(zip(epochs.tolist(), fixes))
    for i in range(1, len(errors)):
        x, P = Phi @ x, kalman.predict(P, Phi, Qd)
        if i in fix_at:
            K, P, _ = kalman.correct(P, H, R)
            x = x + K[:, 0] * (errors[i] - fix_at[i] - x[0])
        out[i] = errors[i] - x[0]
    return out


def _timed(clock, key, fn, *args):
    t = time.perf_counter()
    result = fn(*args)
    clock[key] = clock.get(key, 0.0) + time.perf_counter() - t
    return result


def run(scenario, run_index, clock):
    """Fused position errors (samples, 3), m, NED, of run ``run_index`` of ``scenario``
    (paper-like: output samples at the IMU rate, aligned SM fixes, no gate), one step at a
    time; ``clock`` (dict) receives the seconds of each stage."""
    truth = mc.truth_of(scenario)
    mech, h, seed = scenario.ins.mechanization, truth.imu_step_s, scenario.montecarlo.seed
    runs = np.array([run_index])
    if truth.step_ratio != 1 or scenario.sm.phase != "aligned" or scenario.fusion.sm_gate_sigma is not None:
        raise ValueError("the reference covers output at the IMU rate, aligned fixes and no gate")
    model = scenario.fusion.model
    samples = len(truth.output_time_s)

    def draws():
        errors = imu_model.error_model(scenario.imu, h, seed, runs)
        return errors, raw_draws(errors, 0, len(truth.delta_theta_b))

    errors, raw = _timed(clock, "imu draws", draws)
    gyro, accel = _timed(clock, "imu errors", imu_errors, errors, raw, 0, truth.delta_theta_b, truth.delta_v_b)
    C0, v0, p0 = truth.mechanization.initial_state(truth)
    if model == "eskf":
        transitions = _eskf_transitions(scenario, truth)  # before the clock: generous to the reference
        return _timed(clock, "eskf", _eskf, scenario, truth, gyro, accel, runs, transitions)
    position = _timed(clock, "ins", ins_run, mech, C0, v0, p0, truth.delta_theta_b + gyro, truth.delta_v_b + accel, h)
    error_n = position - truth.position_n
    if model == "mems":
        return error_n
    sm_at = scene_matching.fix_indices(scenario.sm, h, samples)
    sm_err = _timed(clock, "fix draws", scene_matching.sm_errors, scenario.sm, sm_at, samples, seed, runs)[0]
    prior = error_n
    if model == "vn+mems+sm":
        stage = models.VoStage.of(h, scenario.vo, scenario.baro, scenario.fusion, truth.position_n)
        vo = stage.epochs(samples)
        d = visual_odometry.displacements_n(truth.position_n[np.concatenate([[0], vo.indices])])

        def vo_draws():
            return (visual_odometry.vo_errors(stage.vo, len(vo.indices), seed, runs, d)[0, 1:],
                    visual_odometry.baro_errors(stage.baro, len(vo.indices), seed, runs)[0, 1:])

        vo_err, baro_err = _timed(clock, "fix draws", vo_draws)
        prior = np.stack([_timed(clock, "filters", axis_filter, stage.horizontal, h, error_n[:, a], vo_err[:, a], vo.indices)
                          for a in range(2)]
                         + [_timed(clock, "filters", axis_filter, stage.vertical, h, error_n[:, 2], baro_err, vo.indices)],
                         axis=1)
        spec = models.sm_stage_filter(scenario.sm, scenario.fusion)
    else:
        spec = models.mems_sm_filter(scenario.sm, scenario.fusion)
    fused = prior.copy()
    for a in range(2):
        fused[:, a] = _timed(clock, "filters", axis_filter, spec, h, prior[:, a], sm_err[:, a], sm_at)
    return fused


def _eskf(scenario, truth, gyro, accel, runs, transitions):
    """The closed-loop ESKF of ``fusion/eskf.py`` (no Gauss-Markov states), one run, one IMU
    step at a time, with its own covariance; Phi and Qd per step are given."""
    mech, h, seed = scenario.ins.mechanization, truth.imu_step_s, scenario.montecarlo.seed
    sched = eskf.schedule(scenario)  # the noise model and the event grid only
    noise = sched.noise
    if noise.gauss_markov is not None:
        raise ValueError("the reference ESKF has no Gauss-Markov states")
    Phi, Qd = transitions
    draws = eskf._Errors.draw(scenario, truth, runs)
    vo_m, baro_m, sm_m = draws.vo_m[0], draws.baro_m[0], draws.sm_m[0]
    H_vo, H_sm = eskf.observation_matrices()
    R_vo = np.diag([noise.r_vo_m2, noise.r_vo_m2, noise.r_baro_m2])
    R_sm = noise.r_sm_m2 * np.eye(2)
    vo_at = dict(zip(sched.events.tolist(), sched.vo_epoch.tolist()))
    sm_at = dict(zip(sched.events.tolist(), sched.sm_fix.tolist()))
    C, v, p = truth.mechanization.initial_state(truth)
    C, v, p = C.copy(), v.copy(), p.copy()
    b_g, b_a = np.full(3, noise.gyro_uniform_mean_rps), np.full(3, noise.accel_uniform_mean_mps2)
    e_vo, d_vo = np.zeros(2), np.full(2, noise.vo_drift_mean_mps)
    P = np.diag(noise.p0)
    out = np.empty((len(truth.delta_theta_b) + 1, 3))
    out[0] = p - truth.position_n[0]

    def inject(dx):
        nonlocal C, v, p, b_g, b_a, e_vo, d_vo
        C = rotation(dx[eskf.ATT]) @ C
        v, p = v - dx[eskf.VEL], p - dx[eskf.POS]
        b_g, b_a = b_g - dx[eskf.BG], b_a - dx[eskf.BA]
        e_vo, d_vo = e_vo - dx[eskf.EVO], d_vo - dx[eskf.DVO]

    for k in range(len(truth.delta_theta_b)):
        dtheta = truth.delta_theta_b[k] + gyro[k] - b_g * h
        dv = truth.delta_v_b[k] + accel[k] - b_a * h
        C, v, p = ins_step(mech, C, v, p, dtheta, dv, h)
        e_vo = e_vo + d_vo * h
        P = kalman.predict(P, Phi[k], Qd[k])
        i = k + 1
        true_n = truth.position_n[i]
        if vo_at.get(i, -1) >= 0:
            epoch = vo_at[i]
            y = np.concatenate([p[:2] + e_vo - (true_n[:2] + vo_m[epoch]), [p[2] - (true_n[2] + baro_m[epoch])]])
            K, P, _ = kalman.correct(P, H_vo, R_vo)
            inject(K @ y)
        if sm_at.get(i, -1) >= 0:
            K, P, _ = kalman.correct(P, H_sm, R_sm)
            inject(K @ (p[:2] - (true_n[:2] + sm_m[sm_at[i]])))
        out[i] = p - true_n
    return out


def _eskf_transitions(scenario, truth):
    """Phi and Qd (steps, n, n) of every IMU step (computed before the clock starts)."""
    noise = eskf.schedule(scenario).noise
    return eskf.discretize(eskf.system_matrices(truth), eskf.continuous_noise(noise), truth.imu_step_s)
