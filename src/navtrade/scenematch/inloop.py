"""Scene matching in the loop: rendered camera views, a search around the navigation, PnP fixes.

At SM fix ``j`` of run ``r`` (``sm.source = "images"``):

1. **View.** The camera's image is rendered from the map's ``image_band`` at the *true* pose
   (:func:`navtrade.scenematch.camera.render`), with the appearance change drawn from
   ``noise.epoch_generator(seed, "sm_image", r, j)``.
2. **Search window.** The navigation's *predicted* pose (position from the filter, attitude
   from the INS) projects the image onto the map: its footprint. The reference window is
   the footprint's bounding box grown by ``sm.search_sigma`` times the filter's predicted
   position sigma (the larger horizontal axis), clipped to the map.
3. **Rectification.** The image is warped onto the map grid through the predicted pose
   (an ortho view at the map's pixel size, north up), so every matcher sees a near-identity
   registration (a translation by the navigation error, small rotation and scale from the
   attitude and altitude errors); outside the footprint it is the image's mean grey.
4. **Matching.** ORB and SIFT take windows up to :data:`MATCHER_INPUT_PX` px a side;
   larger windows are downsampled (the rectified image with them, by the same factor) to
   that size. The network takes its 128 px input: the window is the footprint's box alone
   (its capture range is the ~12 px its training warps cover, see ``docs/scenematch.md``),
   and both images are resized to 128 px.
5. **PnP.** Grid points of the camera image (one every 16 px) go through the rectification,
   the matcher's affine and the geotransform to flat-ground NED points; ``sm.pnp`` (SQPnP by
   default) gives the camera pose, whose position is the fix (the camera sits at the body
   origin). The PnP residual is the RMS reprojection error, px.

A fix is *lost* when the window leaves the map, the matcher has no estimate or PnP fails;
the filter then skips the update. The filters' innovation gate (``fusion.sm_gate_sigma``)
accepts or rejects the others. Every fix is recorded (:meth:`FixProvider.table`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navtrade.config import Scenario, ScenarioError
from navtrade.scenematch import camera as cam
from navtrade.scenematch import georef
from navtrade.scenematch.geometry import grid_points
from navtrade.scenematch.pnp import project, solve_position
from navtrade.sensors import noise

MATCHER_INPUT_PX = 512
"""Largest search-window side (px) given to ORB/SIFT; larger windows are downsampled to it."""
PNP_GRID_SPACING_PX = 16
"""Image grid points used for PnP: 8 x 8 = 64 at 128 px."""

STATUS = ("accepted", "rejected", "lost")
STAGES = ("render_ms", "search_ms", "match_ms", "pnp_ms")


class PerfectMatcher:
    """The reference stand-in: the true registration of the rectified image, when the true
    footprint's centre lies in the window (a perfect matcher finds only what it searches)."""

    name = "perfect"


@dataclass
class _Attempt:
    """One run's fix attempt (internal record)."""

    fix_n: np.ndarray  # (2,) m NED, NaN when lost
    window_px: int
    inliers: int
    score: float
    residual_px: float
    reason: str
    truth_in_window: bool
    stage_ms: tuple[float, ...] = (np.nan,) * 4  # CPU time of render, search, match, PnP


def _h(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (n, 2) through a homography (3, 3)."""
    q = np.c_[pts, np.ones(len(pts))] @ H.T
    return q[:, :2] / q[:, 2:3]


def _translation(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def _resize_matrix(fx: float, fy: float) -> np.ndarray:
    """Pixel-centre map of a resize by (fx, fy): ``x' = f (x + 0.5) - 0.5``."""
    return np.array([[fx, 0.0, 0.5 * fx - 0.5], [0.0, fy, 0.5 * fy - 0.5], [0.0, 0.0, 1.0]])


def _ncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """Normalized cross-correlation of two images over a mask (the match score)."""
    x, y = a[mask].astype(np.float64), b[mask].astype(np.float64)
    if x.size < 16:
        return float("nan")
    x, y = x - x.mean(), y - y.mean()
    d = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / d) if d > 0 else float("nan")


def make_matcher(name: str):
    """A matcher of :data:`navtrade.scenematch.matchers.MATCHERS` (or ``"perfect"``)."""
    if name == "perfect":
        return PerfectMatcher()
    from navtrade.scenematch.matchers import get_matcher

    return get_matcher(name)


def check_on_map(scenario: Scenario, truth, geomap: georef.GeoMap) -> None:
    """Refuse (ScenarioError, one line) a flight whose camera footprint leaves the map at an SM epoch."""
    from navtrade.fusion.models import sm_epochs

    samples = sm_epochs(scenario.sm, scenario.trajectory.step_s, len(truth.output_time_s)).indices
    imu = samples * truth.step_ratio
    corners = cam.corners_px(scenario.camera)
    ground = scenario.map.ground_down_m
    for k in imu:
        if truth.position_n[k, 2] >= ground:
            raise ScenarioError(f"trajectory: at t = {truth.time_s[k]:g} s the camera is not above the ground "
                                f"(map.ground_down_m = {ground})")
        g = cam.ground_points(scenario.camera, truth.C_nb[k], truth.position_n[k], ground, corners)
        px = geomap.to_px(g)
        if not geomap.inside(px).all():
            e_min, e_max, n_min, n_max = geomap.bounds_en_m()
            bad = g[~geomap.inside(px)][0]
            e, n = bad[1] + geomap.origin_en_m[0], bad[0] + geomap.origin_en_m[1]
            raise ScenarioError(
                f"trajectory leaves the map: at t = {truth.time_s[k]:g} s the camera footprint reaches "
                f"NED ({bad[0]:.0f}, {bad[1]:.0f}) m = E {e:.0f}, N {n:.0f} m, outside {geomap.path} "
                f"(E {e_min:.0f}..{e_max:.0f}, N {n_min:.0f}..{n_max:.0f} m; move map.origin_e_m/origin_n_m)"
            )


class FixProvider:
    """SM fixes from rendered images for a batch of runs (see the module docstring).

    Call it at each SM fix with the navigation's predicted state; it returns the fixes
    and keeps a record of every attempt.

    Parameters
    ----------
    scenario : the scenario (``camera``, ``map``, ``sm``, seed).
    truth : its truth trajectory.
    runs : (runs,) run indices (they key the image draws).
    matcher : a matcher object (default: ``sm.matcher``'s).
    """

    def __init__(self, scenario: Scenario, truth, runs: np.ndarray, matcher=None):
        self.scenario, self.truth, self.runs = scenario, truth, np.asarray(runs)
        self.map = georef.load(scenario.map)
        check_on_map(scenario, truth, self.map)
        self.matcher = make_matcher(scenario.sm.matcher) if matcher is None else matcher
        self.K = cam.intrinsics(scenario.camera)
        size = scenario.camera.resolution_px
        self.grid = grid_points(size, PNP_GRID_SPACING_PX)
        self.centre_px = np.full((1, 2), (size - 1) / 2.0)
        self._attempts: dict[int, list[_Attempt]] = {}
        self._samples: dict[int, int] = {}
        self._predicted: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------------ the filters' hook

    def __call__(self, fix: int, sample: int, predicted_n: np.ndarray, C_nb: np.ndarray, sigma_m: np.ndarray) -> np.ndarray:
        """Fixes of every run at SM fix ``fix``.

        Parameters
        ----------
        fix : fix number (0, 1, ...).
        sample : output sample of the fix.
        predicted_n : (runs, 3), m, NED, the navigation's predicted position (about the truth's origin).
        C_nb : (runs, 3, 3), the navigation's attitude.
        sigma_m : (2,), m, the filter's predicted horizontal position sigma (north, east).

        Returns
        -------
        ndarray, shape (runs, 2), m, NED north/east camera positions; NaN where lost.
        """
        attempts = [self._attempt(int(r), fix, sample, predicted_n[i], C_nb[i], sigma_m) for i, r in enumerate(self.runs)]
        self._attempts[fix], self._samples[fix], self._predicted[fix] = attempts, sample, predicted_n[:, :2].copy()
        return np.stack([a.fix_n for a in attempts])

    def table(self, accepted: np.ndarray) -> dict[str, np.ndarray]:
        """The per-fix record, one row per (run, fix) attempted, as columns.

        ``accepted`` (runs, fixes) is the filter's verdict; a lost fix is ``lost`` whatever it says.
        Columns: ``run``, ``fix``, ``time_s``, ``window_px`` (the window's larger side, map px),
        ``window_m``, ``inliers`` (RANSAC inliers, -1 for matchers without), ``score`` (NCC of
        the registered images), ``pnp_residual_px``, ``fix_error_m`` (horizontal, against the
        true position), ``status`` (:data:`STATUS`), ``reason`` (why lost), ``truth_in_window``,
        ``true_x_m``/``true_y_m``, ``fix_x_m``/``fix_y_m``, ``predicted_x_m``/``predicted_y_m`` (NED).
        """
        rows: dict[str, list] = {k: [] for k in (
            "run", "fix", "time_s", "window_px", "window_m", "inliers", "score", "pnp_residual_px", "fix_error_m",
            "status", "reason", "truth_in_window", "true_x_m", "true_y_m", "fix_x_m", "fix_y_m",
            "predicted_x_m", "predicted_y_m", *STAGES)}
        for fix in sorted(self._attempts):
            sample = self._samples[fix]
            true = self.truth.position_n[sample * self.truth.step_ratio, :2]
            for i, a in enumerate(self._attempts[fix]):
                lost = not np.all(np.isfinite(a.fix_n))
                rows["run"].append(int(self.runs[i]))
                rows["fix"].append(fix)
                rows["time_s"].append(float(self.truth.output_time_s[sample]))
                rows["window_px"].append(a.window_px)
                rows["window_m"].append(a.window_px * self.map.gsd_m)
                rows["inliers"].append(a.inliers)
                rows["score"].append(a.score)
                rows["pnp_residual_px"].append(a.residual_px)
                rows["fix_error_m"].append(float(np.hypot(*(a.fix_n - true))))
                rows["status"].append("lost" if lost else ("accepted" if accepted[i, fix] else "rejected"))
                rows["reason"].append(a.reason)
                rows["truth_in_window"].append(a.truth_in_window)
                rows["true_x_m"].append(float(true[0]))
                rows["true_y_m"].append(float(true[1]))
                rows["fix_x_m"].append(float(a.fix_n[0]))
                rows["fix_y_m"].append(float(a.fix_n[1]))
                rows["predicted_x_m"].append(float(self._predicted[fix][i, 0]))
                rows["predicted_y_m"].append(float(self._predicted[fix][i, 1]))
                for stage, ms in zip(STAGES, a.stage_ms):
                    rows[stage].append(ms)
        return {k: np.asarray(v) for k, v in rows.items()}

    # ------------------------------------------------------------------ one attempt

    def _attempt(self, run: int, fix: int, sample: int, predicted_n: np.ndarray, C_nb: np.ndarray,
                 sigma_m: np.ndarray) -> _Attempt:
        import time

        import cv2

        clock = [time.process_time()]

        def lap() -> None:
            clock.append(time.process_time())

        sc, geo = self.scenario, self.map
        k = sample * self.truth.step_ratio
        ground = sc.map.ground_down_m
        rng = noise.epoch_generator(sc.montecarlo.seed, "sm_image", run, fix)
        img = cam.render(sc.camera, geo.image_source, geo.px_from_ned, self.truth.C_nb[k], self.truth.position_n[k],
                         ground, rng)
        lap()
        to_map = np.linalg.inv(cam.image_from_ground(sc.camera, C_nb, predicted_n, ground) @ geo.ned_from_px)
        true_to_map = np.linalg.inv(cam.image_from_ground(sc.camera, self.truth.C_nb[k], self.truth.position_n[k],
                                                          ground) @ geo.ned_from_px)
        foot = _h(to_map, cam.corners_px(sc.camera))
        centre = _h(to_map, self.centre_px)[0]
        true_centre = _h(true_to_map, self.centre_px)[0]
        lost = lambda reason, window=0, inliers=0, score=np.nan, inside=False: _Attempt(  # noqa: E731
            np.full(2, np.nan), window, inliers, score, np.nan, reason, inside)

        # rectified image: the footprint's box on the map grid
        lo, hi = np.floor(foot.min(axis=0)), np.ceil(foot.max(axis=0))
        if not np.all(np.isfinite(lo)) or np.any(hi - lo > 8 * sc.camera.resolution_px):
            return lost("footprint unusable")
        rect_size = (hi - lo + 1).astype(int)
        rect_from_img = _translation(-lo[0], -lo[1]) @ to_map
        fill = float(img.mean())
        rect = cv2.warpPerspective(img, rect_from_img, tuple(int(v) for v in rect_size), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
        valid = cv2.warpPerspective(np.ones_like(img), rect_from_img, tuple(int(v) for v in rect_size),
                                    flags=cv2.INTER_NEAREST, borderValue=0) > 0

        # search window
        net = getattr(self.matcher, "name", "") == "net"
        margin = 0.0 if net else sc.sm.search_sigma * float(np.max(sigma_m)) / geo.gsd_m
        w0 = np.floor(lo - margin).astype(int)
        w1 = np.ceil(hi + margin).astype(int)
        rows, cols = geo.shape
        w0 = np.maximum(w0, 0)
        w1 = np.minimum(w1, [cols - 1, rows - 1])
        window_px = int(max(w1 - w0 + 1))
        if np.any(w1 - w0 + 1 < rect_size // 2):
            return lost("window off map", max(window_px, 0))
        inside = bool(np.all(true_centre >= w0) and np.all(true_centre <= w1))
        window = geo.reference[w0[1] : w1[1] + 1, w0[0] : w1[0] + 1]
        win_from_map = _translation(-w0[0], -w0[1])
        lap()

        # registration: rectified image px -> window px
        if isinstance(self.matcher, PerfectMatcher):
            A = win_from_map @ true_to_map @ np.linalg.inv(rect_from_img) if inside else None
            inliers = -1
        else:
            A, inliers = self._register(window, rect, net)
        if A is None:
            return lost("no match", window_px, inliers, inside=inside)
        A3 = A if A.shape == (3, 3) else np.vstack([A, [0.0, 0.0, 1.0]])
        warped = cv2.warpPerspective(window, np.linalg.inv(A3), tuple(int(v) for v in rect_size), flags=cv2.INTER_LINEAR)
        score = _ncc(warped, rect, valid)
        lap()

        # PnP on the camera image's grid points
        map_px = _h(np.linalg.inv(win_from_map) @ A3 @ rect_from_img, self.grid)
        ground_n = geo.to_ned(map_px)
        ref = predicted_n.copy()
        world = np.c_[ground_n - ref[:2], np.full(len(ground_n), ground - ref[2])]
        pose = solve_position(self.grid, world, self.K, sc.sm.pnp)
        if pose is None:
            return lost("pnp failed", window_px, inliers, score, inside)
        C_w, R_cw = pose
        residual = float(np.sqrt(np.mean(np.sum((project(world, C_w, R_cw, self.K) - self.grid) ** 2, axis=1))))
        lap()
        stage_ms = tuple(1e3 * b - 1e3 * a for a, b in zip(clock, clock[1:]))
        return _Attempt(C_w[:2] + ref[:2], window_px, inliers, score, residual, "", inside, stage_ms)

    def _register(self, window: np.ndarray, rect: np.ndarray, net: bool) -> tuple[np.ndarray | None, int]:
        """The matcher's affine rectified px -> window px (3, 3) and its inliers (-1: none counted)."""
        import cv2

        if net:
            size = self.matcher.size
            S_w = _resize_matrix(size / window.shape[1], size / window.shape[0])
            S_r = _resize_matrix(size / rect.shape[1], size / rect.shape[0])
            w = cv2.resize(window, (size, size), interpolation=cv2.INTER_AREA)
            r = cv2.resize(rect, (size, size), interpolation=cv2.INTER_AREA)
            A = self.matcher.estimate_affine(w, r)
            return (None if A is None else np.linalg.inv(S_w) @ np.vstack([A, [0, 0, 1]]) @ S_r), -1
        f = min(1.0, MATCHER_INPUT_PX / max(window.shape))
        S_w = S_r = np.eye(3)
        if f < 1.0:  # both by the same factor, each rounded to whole pixels
            (window, S_w), (rect, S_r) = (_shrink(window, f), _shrink(rect, f))
        A, inliers = self.matcher.match(window, rect)
        if A is None:
            return None, inliers
        return np.linalg.inv(S_w) @ np.vstack([A, [0.0, 0.0, 1.0]]) @ S_r, inliers


def _shrink(img: np.ndarray, f: float) -> tuple[np.ndarray, np.ndarray]:
    """``img`` resized by about ``f`` (INTER_AREA) and the pixel map of the resize (3, 3)."""
    import cv2

    h, w = img.shape
    size = (max(1, round(w * f)), max(1, round(h * f)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA), _resize_matrix(size[0] / w, size[1] / h)


# ---------------------------------------------------------------------- into the filters


def linear_observer(provider: FixProvider, C_nb_at_fixes: np.ndarray, gate_sigma: float | None,
                    accepted: np.ndarray):
    """The :data:`navtrade.fusion.models.SmObserver` of a provider for the linear models.

    ``C_nb_at_fixes`` (runs, fixes, 3, 3) is the free INS's attitude at the fixes (the linear
    models estimate positions only). A fix is rejected when the innovation of either axis
    exceeds ``gate_sigma`` sigma (one fix, one verdict, as in the ESKF); ``accepted``
    (runs, fixes) receives the verdicts.
    """
    from navtrade.fusion.models import sm_epochs

    truth = provider.truth
    sc = provider.scenario
    samples = sm_epochs(sc.sm, sc.trajectory.step_s, len(truth.output_time_s)).indices

    def observe(j: int, predicted_error_n: np.ndarray, prior_var_m2: float, innovation_var_m2: float) -> np.ndarray:
        true_n = truth.position_n[samples[j] * truth.step_ratio]
        sigma = np.full(2, np.sqrt(prior_var_m2))
        fix_error = provider(j, int(samples[j]), true_n + predicted_error_n, C_nb_at_fixes[:, j], sigma) - true_n[:2]
        ok = np.all(np.isfinite(fix_error), axis=1)
        if gate_sigma is not None:
            innovation = predicted_error_n[:, :2] - fix_error
            ok &= np.all(np.abs(innovation) <= gate_sigma * np.sqrt(innovation_var_m2), axis=1)
        accepted[:, j] = ok
        return np.where(ok[:, None], fix_error, np.nan)

    return observe


def position_errors(scenario: Scenario, runs: np.ndarray, records: list | None = None) -> np.ndarray:
    """Navigation position errors with SM in the loop, m, NED, (runs, samples, 3).

    ``records``, when given, receives the batch's per-fix table (:meth:`FixProvider.table`).
    """
    from navtrade import ins
    from navtrade.experiments import montecarlo
    from navtrade.fusion import eskf, models

    truth = montecarlo.truth_of(scenario)
    runs = np.asarray(runs)
    provider = FixProvider(scenario, truth, runs)
    if scenario.fusion.model == "eskf":
        result = eskf.run(scenario, truth, runs, sm_fixes=provider)
        errors, accepted = result.position_error_n, result.sm_accepted
    else:
        gyro, accel = montecarlo.imu_errors(scenario, runs)
        ins_errors = montecarlo.ins_position_errors(scenario, runs)
        sm = models.sm_epochs(scenario.sm, scenario.trajectory.step_s, len(truth.output_time_s))
        C_nb = ins.integrate(truth, gyro, accel).C_nb[:, sm.indices * truth.step_ratio]
        accepted = np.zeros((len(runs), len(sm.indices)), dtype=bool)
        observe = linear_observer(provider, C_nb, scenario.fusion.sm_gate_sigma, accepted)
        errors = models.fuse(scenario, ins_errors, runs, montecarlo.vo_stage_of(scenario, runs), sm_observe=observe,
                             track_n=truth.position_n[:: truth.step_ratio])
    if records is not None:
        records.append(provider.table(accepted))
    return errors


def check(scenario: Scenario) -> None:
    """Everything ``sm.source = "images"`` needs, refused in one line before any computing:
    a usable map, the flight on it, the matcher (OpenCV / torch present)."""
    from navtrade.experiments.montecarlo import truth_of

    if scenario.fusion.model == "mems":
        return
    geomap = georef.load(scenario.map)
    check_on_map(scenario, truth_of(scenario), geomap)
    try:
        make_matcher(scenario.sm.matcher)
    except ImportError as err:
        raise ScenarioError(f"sm.matcher = {scenario.sm.matcher!r}: needs the vision extra ({err})") from None


FIX_COLUMNS_FORMAT = {"window_m": ".1f", "score": ".4f", "pnp_residual_px": ".3f", "fix_error_m": ".2f",
                      "true_x_m": ".2f", "true_y_m": ".2f", "fix_x_m": ".2f", "fix_y_m": ".2f",
                      "predicted_x_m": ".2f", "predicted_y_m": ".2f", "time_s": "g",
                      **{stage: ".2f" for stage in STAGES}}


def concat(tables: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One per-fix table from the batches' tables."""
    return {k: np.concatenate([t[k] for t in tables]) for k in tables[0]}


def summary(table: dict[str, np.ndarray]) -> dict[str, float | int | None]:
    """Counts and shares of the fixes, and the fix errors (m) of those found."""
    n = len(table["status"])
    found = table["status"] != "lost"
    err = table["fix_error_m"][found]
    return {
        "attempted": n,
        "accepted": int(np.sum(table["status"] == "accepted")),
        "rejected": int(np.sum(table["status"] == "rejected")),
        "lost": int(np.sum(~found)),
        "lost_share": float(np.mean(~found)) if n else None,
        "truth_outside_window": int(np.sum(~table["truth_in_window"])),
        "median_fix_error_m": float(np.median(err)) if err.size else None,
        "median_accepted_fix_error_m": (float(np.median(table["fix_error_m"][table["status"] == "accepted"]))
                                        if np.any(table["status"] == "accepted") else None),
    }


def write_outputs(scenario: Scenario, ds, tables: list[dict[str, np.ndarray]], out) -> dict:
    """``fixes.csv`` and ``sm_map.png`` in ``out``; returns the :func:`summary`."""
    import csv
    from pathlib import Path

    from navtrade import labels, plots
    from navtrade.experiments.montecarlo import truth_of

    out = Path(out)
    table = concat(tables)
    with open(out / "fixes.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(list(table))
        for i in range(len(table["run"])):
            writer.writerow([format(table[k][i], FIX_COLUMNS_FORMAT.get(k, "")) for k in table])
    geomap = georef.load(scenario.map)
    truth = truth_of(scenario)
    every = slice(None, None, truth.step_ratio)
    true_n = truth.position_n[every]
    rows, cols = geomap.shape
    edges = geomap.to_ned(np.array([[-0.5, -0.5], [cols - 0.5, rows - 0.5]]))
    extent = (edges[0, 1], edges[1, 1], edges[1, 0], edges[0, 0])
    fig = plots.sm_fix_map(geomap.reference, extent, true_n, true_n + ds.error_n.isel(run=0).values, table,
                           title=f"{scenario.sm.matcher} matcher, run 0")
    plots.save(fig, out / "sm_map.png", labels.scenario_title(scenario))
    return summary(table)
