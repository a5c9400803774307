"""Evaluation in pixels, metres and milliseconds, and the SM error model for the navigation simulator.

For each pair of a fixed test set (:func:`navtrade.scenematch.data.test_pairs`): the matcher's
affine, its grid RMSE against the true affine (px, reference crop), the camera position by PnP from
the estimated affine against the position from the true affine (m), and the time taken.

``sm_model`` (what ``navtrade run --sm-from`` reads), with ``gate_m = 5 px * gsd_m``:

- a pair is an *outlier* when the matcher gives no estimate, PnP fails, or the horizontal position
  error exceeds ``gate_m``; ``outlier_probability`` is the outlier share;
- ``accuracy_x_m`` (north, the ``n`` frame's x) and ``accuracy_y_m`` (east) are the uniform full
  widths ``a = sqrt(12) * sigma`` of the inlier error per axis, ``sigma`` the inlier RMS (bias
  included); ``accuracy_m`` is the larger of the two;
- ``latency_s`` is the median single-thread CPU time per pair, matching plus PnP.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from navtrade.scenematch import pnp as smpnp
from navtrade.scenematch.data import PAIR_SETS, load_scene, test_pairs
from navtrade.scenematch.geometry import grid_rmse_px

GATE_PX = 5.0  # outlier gate, in reference pixels (times the map's GSD for metres)
TIMING_PAIRS_ALL_THREADS = 50


def _set_threads(n: int) -> None:
    import cv2

    cv2.setNumThreads(n)
    try:
        import torch

        torch.set_num_threads(n)
    except ImportError:  # classical matchers need no torch
        pass


def _stats(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return {"median": None, "p90": None}
    return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90))}


def sm_model(err_en: np.ndarray, ok: np.ndarray, gate_m: float, latency_s: float) -> dict:
    """Fit the simulator's SM error model.

    Parameters
    ----------
    err_en : ndarray, shape (n, 2)
        Horizontal position error (east, north) per pair, m; rows of failed pairs are ignored.
    ok : ndarray of bool, shape (n,)
        Pair has a position estimate.
    gate_m : float
        Horizontal error above which an estimate counts as an outlier, m.
    latency_s : float
        Median time per pair, s.
    """
    n = len(ok)
    horiz = np.where(ok, np.hypot(err_en[:, 0], err_en[:, 1]), np.inf)
    inl = ok & (horiz <= gate_m)
    if inl.any():
        sig_e = float(np.sqrt(np.mean(err_en[inl, 0] ** 2)))
        sig_n = float(np.sqrt(np.mean(err_en[inl, 1] ** 2)))
    else:  # nothing usable: say so through the outlier rate, keep widths at the gate
        sig_e = sig_n = gate_m / np.sqrt(12.0)
    a_x, a_y = np.sqrt(12.0) * sig_n, np.sqrt(12.0) * sig_e
    return {
        "accuracy_x_m": float(a_x),
        "accuracy_y_m": float(a_y),
        "accuracy_m": float(max(a_x, a_y)),
        "outlier_probability": float(1.0 - inl.sum() / n) if n else 1.0,
        "latency_s": float(latency_s),
        "distribution": "uniform",
    }


def evaluate(matcher_name: str, pairs: str = "easy", checkpoint: str | Path | None = None,
             pnp_method: str = smpnp.DEFAULT_METHOD, n_pairs: int | None = None, passes: int = 2,
             timing_all_threads: int = TIMING_PAIRS_ALL_THREADS) -> dict:
    """Run one matcher on one pair set; returns the report (see the module docstring)."""
    import cv2

    from navtrade.scenematch.matchers import DEFAULT_CHECKPOINT, get_matcher

    if pnp_method not in smpnp.METHODS:
        raise ValueError(f"unknown PnP method {pnp_method!r}; choose from {smpnp.METHODS}")
    _set_threads(1)
    matcher = get_matcher(matcher_name, checkpoint, passes)
    size = getattr(matcher, "size", 128)
    ps = test_pairs(pairs, n_pairs, size)
    scene = load_scene(ps.scene)
    gsd = scene.gsd_m
    K = smpnp.camera_matrix(size)
    n = len(ps)

    matcher.estimate_affine(ps.ref[0], ps.img[0])  # warm-up (first-call allocations)
    rmse = np.full(n, np.inf)
    t_match = np.zeros(n)
    t_pnp = np.zeros(n)
    pos_err = np.full((n, 3), np.nan)
    per_method = {m: np.full((n, 3), np.nan) for m in smpnp.METHODS}
    per_method_t = {m: [] for m in smpnp.METHODS}
    for k in range(n):
        c0 = time.process_time()
        A = matcher.estimate_affine(ps.ref[k], ps.img[k])
        c1 = time.process_time()
        C = None
        if A is not None:
            u, w = smpnp.correspondences(A, ps.corner_px[k], gsd, size)
            r = smpnp.solve_position(u, w, K, pnp_method)
            C = None if r is None else r[0]
        c2 = time.process_time()
        t_match[k], t_pnp[k] = c1 - c0, c2 - c1
        if A is None:
            continue
        rmse[k] = grid_rmse_px(A, ps.A[k], size)
        C_true = smpnp.position_from_affine(ps.A[k], gsd, size, "sqpnp")
        if C is not None:
            pos_err[k] = C - C_true
        for m in smpnp.METHODS:
            t0 = time.process_time()
            rm = smpnp.solve_position(u, w, K, m)
            per_method_t[m].append(time.process_time() - t0)
            if rm is not None:
                per_method[m][k] = rm[0] - C_true

    # all threads: wall time on a subset
    n_all = min(n, timing_all_threads)
    threads = os.cpu_count() or 1
    _set_threads(threads)
    w_match, w_pnp = [], []
    for k in range(n_all):
        w0 = time.perf_counter()
        A = matcher.estimate_affine(ps.ref[k], ps.img[k])
        w1 = time.perf_counter()
        if A is not None:
            u, w = smpnp.correspondences(A, ps.corner_px[k], gsd, size)
            smpnp.solve_position(u, w, K, pnp_method)
        w2 = time.perf_counter()
        w_match.append(w1 - w0)
        w_pnp.append(w2 - w1)
    _set_threads(1)

    has_est = np.isfinite(rmse)
    ok = np.isfinite(pos_err[:, 0])
    horiz = np.hypot(pos_err[ok, 0], pos_err[ok, 1])
    vert = np.abs(pos_err[ok, 2])
    total = t_match + t_pnp
    gate_m = GATE_PX * gsd
    latency = float(np.median(total))
    est = rmse[has_est]

    methods = {}
    for m, e in per_method.items():
        okm = np.isfinite(e[:, 0])
        h = np.hypot(e[okm, 0], e[okm, 1])
        methods[m] = {
            "horizontal_m": _stats(h), "vertical_m": _stats(np.abs(e[okm, 2])),
            "share_horizontal_above_gate": float(np.mean(h > gate_m)) if h.size else None,
            "failures": int(has_est.sum() - okm.sum()),
            "time_ms_median": float(np.median(per_method_t[m]) * 1e3) if per_method_t[m] else None,
        }

    report = {
        "matcher": matcher_name,
        "checkpoint": str(getattr(matcher, "checkpoint", "")) or None,
        "checkpoint_iteration": getattr(matcher, "iteration", None),
        "net_passes": passes if matcher_name == "net" else None,
        "pairs": pairs,
        "pair_set": {"region": PAIR_SETS[pairs][0], "bands_ref_img": list(PAIR_SETS[pairs][1]),
                     "seed": PAIR_SETS[pairs][2], "scene": ps.scene},
        "n_pairs": n,
        "pnp": pnp_method,
        "gsd_m": gsd,
        "camera": {"size_px": size, "fov_deg": smpnp.FOV_DEG, "f_px": float(K[0, 0]),
                   "altitude_m_at_scale_1": smpnp.nadir_altitude_m(gsd, size)},
        "grid_rmse_px": {
            "median": float(np.median(est)) if est.size else None,
            "p90": float(np.percentile(est, 90)) if est.size else None,
            "share_below_2px": float(np.mean(rmse < 2.0)),
            "share_below_5px": float(np.mean(rmse < 5.0)),
            "no_estimate_share": float(np.mean(~has_est)),
            "note": "median/p90 over pairs with an estimate; shares over all pairs",
        },
        "position_error_m": {
            "horizontal": _stats(horiz), "vertical": _stats(vert),
            "east": _stats(np.abs(pos_err[ok, 0])), "north": _stats(np.abs(pos_err[ok, 1])),
            "no_position_share": float(np.mean(~ok)),
            "truth": "position by SQPnP from the true affine's correspondences",
        },
        "time_per_pair_ms": {
            "single_thread": {"matching": float(np.median(t_match) * 1e3), "pnp": float(np.median(t_pnp[has_est]) * 1e3) if has_est.any() else None,
                              "total": latency * 1e3, "clock": "process CPU time, 1 thread; median over all pairs (PnP: over pairs with an estimate)"},
            "all_threads": {"matching": float(np.median(w_match) * 1e3), "pnp": float(np.median(w_pnp) * 1e3),
                            "total": float(np.median(np.add(w_match, w_pnp)) * 1e3), "threads": threads,
                            "pairs": n_all, "clock": "wall time, median"},
        },
        "pnp_methods": methods,
        "sm_model": sm_model(pos_err[:, :2], ok, gate_m, latency),
        "sm_model_definition": {
            "gate_m": gate_m, "gate": f"no estimate, PnP failure, or horizontal error > {GATE_PX:g} px x GSD",
            "accuracy": "uniform full width a = sqrt(12) * RMS of inlier error; x = north, y = east; "
                        "accuracy_m = max(x, y)",
            "latency": "median single-thread CPU time per pair, matching + PnP",
        },
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "cpu_count": os.cpu_count(), "opencv": cv2.__version__, **_torch_version()},
    }
    return report


def _torch_version() -> dict:
    try:
        import torch

        return {"torch": torch.__version__}
    except ImportError:
        return {}


def _f(x, fmt="{:.2f}") -> str:
    return "-" if x is None else fmt.format(x)


def to_markdown(r: dict) -> str:
    g, p, t, s = r["grid_rmse_px"], r["position_error_m"], r["time_per_pair_ms"], r["sm_model"]
    lines = [
        f"# Scene matching evaluation: `{r['matcher']}` on `{r['pairs']}` pairs",
        "",
        f"{r['n_pairs']} pairs, scene `{r['pair_set']['scene']}` ({r['gsd_m']:g} m/px), bands "
        f"{' -> '.join(r['pair_set']['bands_ref_img'])}, PnP `{r['pnp']}`"
        + (f", checkpoint `{Path(r['checkpoint']).name}` (iteration {r['checkpoint_iteration']})" if r["checkpoint"] else "")
        + ".",
        "",
        "| metric | value |",
        "|---|---|",
        f"| grid RMSE median / p90 (px) | {_f(g['median'])} / {_f(g['p90'])} |",
        f"| share < 2 px / < 5 px | {_f(g['share_below_2px'], '{:.1%}')} / {_f(g['share_below_5px'], '{:.1%}')} |",
        f"| no estimate | {_f(g['no_estimate_share'], '{:.1%}')} |",
        f"| horizontal position error median / p90 (m) | {_f(p['horizontal']['median'])} / {_f(p['horizontal']['p90'])} |",
        f"| vertical position error median / p90 (m) | {_f(p['vertical']['median'])} / {_f(p['vertical']['p90'])} |",
        f"| time per pair, 1 thread: matching / PnP / total (ms) | {_f(t['single_thread']['matching'])} / "
        f"{_f(t['single_thread']['pnp'], '{:.3f}')} / {_f(t['single_thread']['total'])} |",
        f"| time per pair, {t['all_threads']['threads']} threads: matching / PnP / total (ms) | "
        f"{_f(t['all_threads']['matching'])} / {_f(t['all_threads']['pnp'], '{:.3f}')} / {_f(t['all_threads']['total'])} |",
        "",
        "SM error model (`sm_model`, read by `navtrade run --sm-from`):",
        "",
        "| accuracy_x_m (N) | accuracy_y_m (E) | accuracy_m | outlier_probability | latency_s | distribution |",
        "|---|---|---|---|---|---|",
        f"| {s['accuracy_x_m']:.2f} | {s['accuracy_y_m']:.2f} | {s['accuracy_m']:.2f} | {s['outlier_probability']:.3f} "
        f"| {s['latency_s']:.4f} | {s['distribution']} |",
        "",
        "PnP methods on the same correspondences (horizontal / vertical error, m):",
        "",
        "| method | horizontal median | horizontal p90 | vertical median | share above gate | time (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for m, d in r["pnp_methods"].items():
        lines.append(f"| {m} | {_f(d['horizontal_m']['median'])} | {_f(d['horizontal_m']['p90'])} | "
                     f"{_f(d['vertical_m']['median'])} | {_f(d['share_horizontal_above_gate'], '{:.1%}')} | "
                     f"{_f(d['time_ms_median'], '{:.3f}')} |")
    return "\n".join(lines) + "\n"


def write(report: dict, out_dir: str | Path) -> tuple[Path, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    j, m = out / "eval.json", out / "eval.md"
    j.write_text(json.dumps(report, indent=2) + "\n")
    m.write_text(to_markdown(report))
    return j, m
