"""The measurement-error model a PLKF should assume, fitted to a detector's measured errors.

A camera's detections err in three angles: the bearing's azimuth and elevation and the field
angle (rad).  The paper's R takes them for white noise at fixed levels.  A real detector's
errors are neither: one (observer, neighbour) pair's errors persist from frame to frame, and
part of them is a slowly varying bias.  This module measures that from labelled errors and
turns it into PLKFParams (cbc_estimation.plkf), for `cbc bench plkf` or for a robot's own
detector calibrated on labelled frames.

Input everywhere: errors {(episode, observer, neighbour, ..., step): (azimuth, elevation, field
angle)} in rad, measured minus true.  A key's last element is the frame; the elements before it
name one series (an (episode, observer, neighbour) pair, and in `cbc bench plkf` which of that
neighbour's boxes in the frame), whose consecutive steps are consecutive frames.

  error_figures          per angle: mean, std, lag-1 autocorrelation, the variance of 2-s
                         means, and a white-noise-plus-Gauss-Markov-bias fit (gauss_markov_fit)
  white_r                R's two levels from the errors' spread (the errors taken as white)
  frame_correlated_r     R from the errors' long-run variance (a lag-1 correlated error:
                         ar1_long_run_variance)
  bias_model_r           bias states (plkf: bias_sigma_*, bias_time_s) for the slow part and R
                         for the rest, its own frame-to-frame correlation counted
  scaled_r               every measurement-error variance times one factor
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace

import numpy as np

from .plkf import PLKFParams

ANGLES = ("azimuth", "elevation", "field_angle")
BIAS_FIT_MAX_LAG_S = 4.0        # the lags the Gauss-Markov fit sees (the W-frame means grew up to 4 s)
LONG_RUN_WINDOW_S = 2.0         # the error means of window_long_run_variance (chosen on the bench's seeds 0-3;
                                # on seeds 10-13 the vertical-R row built on it stays overconfident: issue 6 notes)


def lagged_pairs(keys: list, lags: list) -> list:
    """Per lag in `lags`, the [n, 2] indices into keys ((series..., step) of one measurement
    each: the module's key) of the measurement pairs of one series that many frames apart."""
    position = {key: n for n, key in enumerate(keys)}
    out = []
    for lag in lags:
        later = [position.get(key[:-1] + (key[-1] + lag,), -1) for key in keys]
        out.append(np.asarray([(a, b) for a, b in enumerate(later) if b >= 0], int).reshape(-1, 2))
    return out


def gauss_markov_fit(errors: dict, dt_s: float, max_lag_s: float = BIAS_FIT_MAX_LAG_S, lag_step: int = 4) -> dict:
    """White noise plus a slowly varying bias, fitted per error part to measured errors.

    Model e_t = b_t + n_t: n white, b first-order Gauss-Markov (variance s^2, correlation
    time tau), so the lag-k second moment of one pair's errors is C(k) = s^2 exp(-k dt / tau)
    for k >= 1 and C(0) = s^2 + var(n).  log C(k) is fitted by least squares on a line over
    k dt in (0, max_lag_s] (every lag_step-th frame); second moments, not covariances, so a
    bias shared by every pair counts as bias too.  s^2 is held below 0.99 C(0) (white noise
    left for R) and tau at >= one frame.  n is then checked for whiteness: its lag-1
    autocorrelation (C(1) - s^2 exp(-dt / tau)) / (C(0) - s^2), held in [0, 0.95], is what the
    bias leaves of the errors' correlation from one frame to the next (the detector's elevation
    errors keep 0.44 of it: a fast part the slow bias does not hold).  Returns lists per part:
    second_moment_rad2 (C(0)), bias_variance_rad2 (s^2), bias_time_s (tau),
    white_lag1_autocorrelation; nan where no pair has enough frames."""
    keys = list(errors)
    values = np.asarray([errors[key] for key in keys], float).reshape(-1, 3)
    nan3 = [float("nan")] * 3
    if not len(values):
        return {"second_moment_rad2": nan3, "bias_variance_rad2": nan3, "bias_time_s": nan3,
                "white_lag1_autocorrelation": nan3}
    second = np.mean(values ** 2, 0)
    lags, moments = [], []
    frame_lags = list(range(1, int(round(max_lag_s / dt_s)) + 1, lag_step))
    for lag, pairs in zip(frame_lags, lagged_pairs(keys, frame_lags)):
        if len(pairs) >= 10:
            lags.append(lag * dt_s)
            moments.append(np.mean(values[pairs[:, 0]] * values[pairs[:, 1]], 0))
    out = {"second_moment_rad2": second.tolist(), "bias_variance_rad2": list(nan3), "bias_time_s": list(nan3),
           "white_lag1_autocorrelation": list(nan3)}
    if len(lags) < 2:
        return out
    lags, moments = np.asarray(lags), np.asarray(moments)
    for c in range(3):
        ok = moments[:, c] > 0
        if ok.sum() < 2:
            continue
        slope, intercept = np.polyfit(lags[ok], np.log(moments[ok, c]), 1)
        out["bias_variance_rad2"][c] = float(min(np.exp(intercept), 0.99 * second[c]))
        out["bias_time_s"][c] = float(max(-1.0 / slope, dt_s)) if slope < 0 else float("inf")
        if lags[0] == dt_s:                       # frame_lags starts at 1: moments[0] is C(1)
            bias_lag1 = out["bias_variance_rad2"][c] * np.exp(-dt_s / out["bias_time_s"][c])
            rho = (moments[0, c] - bias_lag1) / (second[c] - out["bias_variance_rad2"][c])
            out["white_lag1_autocorrelation"][c] = float(np.clip(rho, 0.0, 0.95))
    return out


def window_long_run_variance(errors: dict, window: int) -> np.ndarray:
    """W times the mean square of the means of W consecutive frames' errors, per error part.
    For independent errors this is their second moment at any W; errors that persist (a
    slowly varying bias of one pair) make it grow with W, which a lag-1 (first-order
    autoregressive) model misses.  The window means take consecutive frames of one series only;
    nan when no pair has W of them."""
    runs = defaultdict(list)
    for key in sorted(errors):
        runs[key[:-1]].append(key)
    means = []
    for keys in runs.values():
        start = 0
        for n in range(1, len(keys) + 1):
            if n == len(keys) or keys[n][-1] != keys[n - 1][-1] + 1:    # a contiguous run ends
                for lo in range(start, n - window + 1, window):
                    means.append(np.mean([errors[k] for k in keys[lo:lo + window]], 0))
                start = n
    if not means:
        return np.full(3, np.nan)
    return window * np.mean(np.square(means), 0)


def error_figures(errors: dict, dt_s: float, window: int) -> dict:
    """Per angle (ANGLES), "{angle}_error_" + mean_rad (a bias no filter removes), std_rad,
    lag1_autocorrelation (between consecutive frames of one pair: R assumes 0, and a filter
    that averages many frames takes correlated errors for independent ones),
    long_run_variance_rad2 (window_long_run_variance over `window` frames), and
    gauss_markov_fit's bias_variance_rad2, second_moment_rad2, bias_time_s and
    white_lag1_autocorrelation; nan where there are no errors."""
    keys = list(errors)
    values = np.asarray([errors[key] for key in keys], float).reshape(-1, 3)
    pairs = lagged_pairs(keys, [1])[0]
    long_run = window_long_run_variance(errors, window)
    bias = gauss_markov_fit(errors, dt_s)
    out = {}
    for c, name in enumerate(ANGLES):
        x = values[:, c]
        mean, std = (float(x.mean()), float(x.std())) if x.size else (float("nan"), float("nan"))
        d = x - mean
        lag1 = float(np.mean(d[pairs[:, 0]] * d[pairs[:, 1]]) / std ** 2) if len(pairs) and std > 0 else float("nan")
        out.update({f"{name}_error_mean_rad": mean, f"{name}_error_std_rad": std,
                    f"{name}_error_lag1_autocorrelation": lag1,
                    f"{name}_error_long_run_variance_rad2": float(long_run[c]),
                    f"{name}_error_bias_variance_rad2": bias["bias_variance_rad2"][c],
                    f"{name}_error_second_moment_rad2": bias["second_moment_rad2"][c],
                    f"{name}_error_bias_time_s": bias["bias_time_s"][c],
                    f"{name}_error_white_lag1_autocorrelation": bias["white_lag1_autocorrelation"][c]})
    return out


def ar1_long_run_variance(variance: float, rho: float) -> float:
    """The long-run variance of a first-order autoregressive error of `variance` and lag-1
    autocorrelation rho, variance (1 + rho) / (1 - rho): what the mean of n frames of it varies
    by, times n, for large n.  A filter that averages many frames sees that variance."""
    return variance * (1 + rho) / (1 - rho)


def white_r(params: PLKFParams, fit: dict) -> PLKFParams:
    """params with R's two levels from errors taken as white: sigma_mu^2 half the bearing
    error's mean square (`bearing_error_rms_rad`, the angle between measured and true bearing:
    two axes), sigma_omega^2 the field angle's variance (error_figures)."""
    return replace(params, sigma_mu2=fit["bearing_error_rms_rad"] ** 2 / 2,
                   sigma_omega2=fit["field_angle_error_std_rad"] ** 2).validate()


def frame_correlated_r(params: PLKFParams, fit: dict) -> PLKFParams:
    """params with R's noise levels fitted to measured errors (error_figures) that are
    correlated from frame to frame.  A filter that averages n frames of errors with lag-1
    autocorrelation rho (a first-order autoregressive model) sees the variance of their mean
    grow as sigma^2 (1 + rho) / (1 - rho) / n, not sigma^2 / n: that long-run variance is the
    R of a filter with a long memory, such as the IMM's steady mode.  sigma^2 is each error's
    second moment (its bias included: no filter removes a bias); sigma_mu^2, one level for
    both bearing axes, is the mean of the azimuth's and the elevation's."""
    def long_run(part: str) -> float:
        rho = min(max(fit[f"{part}_error_lag1_autocorrelation"], 0.0), 0.95)
        return ar1_long_run_variance(fit[f"{part}_error_std_rad"] ** 2 + fit[f"{part}_error_mean_rad"] ** 2, rho)
    return replace(params, sigma_mu2=(long_run("azimuth") + long_run("elevation")) / 2,
                   sigma_omega2=long_run("field_angle")).validate()


def has_bias_fit(fit: dict) -> bool:
    """Whether error_figures found a bias for every angle (enough frames of one pair)."""
    return all(np.isfinite(fit[f"{part}_error_bias_variance_rad2"]) for part in ANGLES)


def bias_model_r(params: PLKFParams, fit: dict, max_time_s: float = 60.0) -> PLKFParams:
    """params with the measurement model of gauss_markov_fit (error_figures' figures): the bias
    states from each error's slowly varying part (plkf: bias_sigma_*), one correlation time for
    all three parts (the geometric mean of theirs, held at <= max_time_s), and R from the rest:
    its variance (the second moment less the bias's) times (1 + rho) / (1 - rho), rho its
    lag-1 autocorrelation.  That factor is the long-run variance of a first-order
    autoregressive error (as in frame_correlated_r), the variance a filter that averages many
    frames sees.  Why: the rest is not white.  With R from its variance alone (before
    2026-12-18), the IMM's vertical NEES was 1.30 on the very episodes R was fitted on, its
    median 1.77 times the chi-square's: the elevation errors keep 0.44 of their correlation
    from one frame to the next once the bias is taken out."""
    def level(part: str) -> tuple[float, float]:
        bias = fit[f"{part}_error_bias_variance_rad2"]
        rho = fit[f"{part}_error_white_lag1_autocorrelation"]
        return ar1_long_run_variance(fit[f"{part}_error_second_moment_rad2"] - bias, rho), bias
    (az_rest, az_bias), (el_rest, el_bias), (th_rest, th_bias) = (level(part) for part in ANGLES)
    times = [min(fit[f"{part}_error_bias_time_s"], max_time_s) for part in ANGLES]
    return replace(params, sigma_mu2=az_rest, sigma_el2=el_rest, sigma_omega2=th_rest, bias_sigma_mu2=az_bias,
                   bias_sigma_el2=el_bias, bias_sigma_omega2=th_bias,
                   bias_time_s=float(np.exp(np.mean(np.log(times))))).validate()


def scaled_r(params: PLKFParams, scale: float) -> PLKFParams:
    """params with every measurement-error variance, white (R) and bias, times scale."""
    return replace(params, sigma_mu2=params.sigma_mu2 * scale, sigma_el2=params.sigma_el2 * scale,
                   sigma_omega2=params.sigma_omega2 * scale, bias_sigma_mu2=params.bias_sigma_mu2 * scale,
                   bias_sigma_el2=params.bias_sigma_el2 * scale,
                   bias_sigma_omega2=params.bias_sigma_omega2 * scale).validate()
