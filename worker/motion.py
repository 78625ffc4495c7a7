"""Measures of how a hand moves, from its positions over time: speed, spectral arc length, jerk, shake.

The label-free rivals (worker/baselines/smoothness.py) rank demos by them, and L2D's task cues and style
signatures (worker/l2d/cues.py, style.py) read them too; they live here so neither depends on the other.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import welch

CONTROL_RATE_HZ = 20.0  # robomimic's (and robosuite's default) control frequency
STILL_SPEED = 1e-9  # m/s: at most this peak speed, the end effector never moved

SPARC_PADDING_DOUBLINGS = 4  # zero-pad the speed to the next power of two, then 4 doublings more
SPARC_MAX_CUTOFF_HZ = 10.0  # the paper's upper bound on the adaptive cutoff
SPARC_THRESHOLD = 0.05  # the normalised amplitude that sets the adaptive cutoff
# Physiological tremor (8-12 Hz) and corrective jitter lie above it, deliberate arm movement (about 1-2 Hz)
# below; 3 Hz leaves room for the fastest deliberate strokes and sits well under robomimic's Nyquist (10 Hz).
HIGH_FREQUENCY_HZ = 3.0
WELCH_SEGMENT_FRAMES = 64  # 3.2 s at 20 Hz: a 0.31 Hz resolution, several segments in a typical demo


def speed_profile(positions: np.ndarray, rate_hz: float) -> np.ndarray:
    """Speed (units per second) between consecutive positions, by finite differences at the control rate."""
    return np.linalg.norm(np.diff(positions, axis=0), axis=1) * rate_hz


def sparc(speed: np.ndarray, rate_hz: float, *, padding_doublings: int = SPARC_PADDING_DOUBLINGS,
          max_cutoff_hz: float = SPARC_MAX_CUTOFF_HZ, threshold: float = SPARC_THRESHOLD) -> float:
    """Spectral arc length of a speed profile (Balasubramanian et al. 2015): negative, closer to 0 is smoother.

    The magnitude spectrum (zero-padded FFT), normalised by its DC value, is cut at the highest frequency up
    to `max_cutoff_hz` (or Nyquist) whose amplitude is at least `threshold`; SPARC is minus the length of that
    curve over frequency normalised by the cutoff. More submovements, stops and tremor all lengthen it.
    """
    speed = np.asarray(speed, dtype=float)
    if speed.ndim != 1 or len(speed) < 2:
        raise ValueError(f"SPARC needs a 1-d speed profile of at least 2 samples, got shape {speed.shape}")
    if speed.max() <= STILL_SPEED:
        return 0.0
    n = 2 ** (math.ceil(math.log2(len(speed))) + padding_doublings)
    spectrum = np.abs(np.fft.rfft(speed, n))
    spectrum /= spectrum[0]  # the DC value, sum(speed) > 0: a non-negative signal's largest amplitude
    frequencies = np.fft.rfftfreq(n, d=1.0 / rate_hz)
    inside = frequencies <= min(max_cutoff_hz, rate_hz / 2)
    frequencies, spectrum = frequencies[inside], spectrum[inside]
    # At least one bin past DC, so the arc has a length even if the spectrum falls below threshold at once.
    cutoff = max(int(np.flatnonzero(spectrum >= threshold)[-1]), 1)
    f = frequencies[: cutoff + 1] / frequencies[cutoff]
    m = spectrum[: cutoff + 1]
    return -float(np.sum(np.hypot(np.diff(f), np.diff(m))))


def mean_jerk(positions: np.ndarray, rate_hz: float) -> float:
    """Mean magnitude of the third derivative of position (units per second cubed), by finite differences."""
    return float(np.linalg.norm(np.diff(positions, n=3, axis=0), axis=1).mean() * rate_hz**3)


def high_frequency_share(velocity: np.ndarray, rate_hz: float, cutoff_hz: float = HIGH_FREQUENCY_HZ,
                         segment_frames: int = WELCH_SEGMENT_FRAMES) -> float:
    """Share (0..1) of the velocity's power above `cutoff_hz`, summed over axes, from Welch's PSD.

    No detrending: the mean velocity of a deliberate stroke is low-frequency power and belongs in the total.
    Zero velocity has no power anywhere: the share is 0.
    """
    velocity = np.asarray(velocity, dtype=float).reshape(len(velocity), -1)
    frequencies, power = welch(velocity, fs=rate_hz, nperseg=min(segment_frames, len(velocity)), detrend=False,
                               axis=0)
    total = float(power.sum())
    if total <= 0.0:
        return 0.0
    return float(power[frequencies > cutoff_hz].sum() / total)
