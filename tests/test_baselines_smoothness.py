"""The label-free smoothness rivals (sparc, jerk, psd) on synthetic end-effector paths whose order is known:
a minimum-jerk reach, the same reach with a hand tremor, and a reach that stops half way and goes on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from worker.baselines import SMOOTHNESS_METHODS, JerkRanker, PsdRanker, SparcRanker
from worker.baselines.smoothness import (
    CONTROL_RATE_HZ,
    file_control_rate,
    high_frequency_share,
    mean_jerk,
    sparc,
    speed_profile,
)
from worker.l2d.data import Demo
from worker.methods import LABEL_FREE, METHODS, make_method

RATE = CONTROL_RATE_HZ  # 20 Hz, robomimic's
START, GOAL = np.array([-0.1, 0.0, 0.9]), np.array([0.2, 0.1, 0.8])  # a 0.33 m reach


def minimum_jerk(frames: int) -> np.ndarray:
    """Flash and Hogan's minimum-jerk progress 0 -> 1 over `frames` samples: 10 s^3 - 15 s^4 + 6 s^5."""
    s = np.linspace(0.0, 1.0, frames)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def along(progress: np.ndarray) -> np.ndarray:
    return START + progress[:, None] * (GOAL - START)


def demo(name: str, positions: np.ndarray) -> Demo:
    return Demo(name, {"robot0_eef_pos": positions}, np.zeros((len(positions), 7)))


def reach(seconds: float = 4.0) -> np.ndarray:
    return along(minimum_jerk(int(seconds * RATE)))


def with_tremor(positions: np.ndarray, amplitude: float = 0.002, hz: float = 6.0) -> np.ndarray:
    """A 2 mm, 6 Hz tremor on every axis (physiological tremor is 4-12 Hz)."""
    t = np.arange(len(positions))[:, None] / RATE
    return positions + amplitude * np.sin(2 * np.pi * hz * t + np.array([0.0, 1.0, 2.0]))


def stop_and_go() -> np.ndarray:
    """The same reach in the same 4 s: half way in 1.5 s, a 1 s stop, the rest in 1.5 s."""
    half = 0.5 * minimum_jerk(30)
    return along(np.r_[half, np.full(20, 0.5), 0.5 + half])


DEMOS = [demo("demo_0", reach()), demo("demo_1", with_tremor(reach())), demo("demo_2", stop_and_go())]


def scores(method, demos=DEMOS) -> dict[str, float]:  # type: ignore[no-untyped-def]
    return {s.demo: s.score for s in method.score(demos)}


def test_registered_by_name_and_label_free() -> None:
    assert SMOOTHNESS_METHODS == {"sparc": SparcRanker, "jerk": JerkRanker, "psd": PsdRanker}
    for name, cls in SMOOTHNESS_METHODS.items():
        assert name in METHODS and name in LABEL_FREE
        made = make_method(name, control_rate_hz=10.0)
        assert type(made) is cls and made.name == name and made.control_rate_hz == 10.0
        assert made.obs_keys == ("robot0_eef_pos",)
    assert make_method("sparc").control_rate_hz == 20.0


@pytest.mark.parametrize("cls", [SparcRanker, JerkRanker])
def test_a_smooth_reach_beats_tremor_and_stop_and_go(cls) -> None:
    found = scores(cls())
    assert found["demo_0"] > found["demo_1"]
    assert found["demo_0"] > found["demo_2"]


def test_psd_ranks_the_smooth_reach_above_the_tremor() -> None:
    found = scores(PsdRanker())
    assert found["demo_0"] > found["demo_1"]
    assert -1.0 <= found["demo_1"] < -0.1 < -1e-3 < found["demo_0"] <= 0.0  # shares of power, negated


def test_sparc_of_one_minimum_jerk_movement_matches_its_continuous_value() -> None:
    """The reference comes from the continuous speed profile 30 s^2 (1 - s)^2 (s = t / duration), its Fourier
    magnitude by a dense direct sum rather than an FFT: the highest frequency at 5% of DC is 1.67 cycles per
    movement, and the arc length there is 1.408. SPARC does not depend on the movement's duration or size."""
    s = np.linspace(0.0, 1.0, 20_001)
    speed = 30 * s**2 * (1 - s) ** 2
    cycles = np.linspace(0.0, 4.0, 4001)  # per movement duration; the spectrum is below 5% long before 4
    spectrum = np.abs(np.exp(-2j * np.pi * np.outer(cycles, s)) @ (speed * np.gradient(s)))
    spectrum /= spectrum[0]
    cut = np.flatnonzero(spectrum >= 0.05)[-1]
    assert cycles[cut] == pytest.approx(1.67, abs=0.01)
    reference = -np.sum(np.hypot(np.diff(cycles[: cut + 1]) / cycles[cut], np.diff(spectrum[: cut + 1])))
    assert reference == pytest.approx(-1.408, abs=1e-3)
    for seconds, metres in ((2.0, 0.1), (4.0, 0.33), (8.0, 1.0)):
        positions = START + minimum_jerk(int(seconds * RATE))[:, None] * np.array([metres, 0.0, 0.0])
        assert sparc(speed_profile(positions, RATE), RATE) == pytest.approx(reference, abs=0.015)


def test_sparc_of_one_speed_profile_by_hand() -> None:
    """Four speeds [0, 1, 1, 0] padded to 64 samples: the spectrum stays above 5% up to a cutoff the formula
    sets, and the arc length over normalised frequency is computed here again, term by term."""
    speed = np.array([0.0, 1.0, 1.0, 0.0])
    n = 2 ** (2 + 4)
    frequencies = np.arange(n // 2 + 1) * RATE / n
    magnitude = np.array([abs(sum(v * np.exp(-2j * np.pi * k * i / n) for i, v in enumerate(speed)))
                          for k in range(n // 2 + 1)]) / 2.0
    cut = max(i for i in range(len(frequencies)) if frequencies[i] <= 10.0 and magnitude[i] >= 0.05)
    arc = sum(math.hypot((frequencies[i + 1] - frequencies[i]) / frequencies[cut], magnitude[i + 1] - magnitude[i])
              for i in range(cut))
    assert sparc(speed, RATE) == pytest.approx(-arc, rel=1e-12)


def test_jerk_and_psd_in_physical_units() -> None:
    # x = t^3 at 20 Hz: the third difference is 6 / 20^3 a step, so the jerk is 6 m/s^3 everywhere.
    t = np.arange(10) / RATE
    assert mean_jerk(np.stack([t**3, 0 * t, 0 * t], 1), RATE) == pytest.approx(6.0)
    # A constant velocity is all DC; a 6 Hz velocity is all above the 3 Hz cutoff.
    frames = np.arange(200) / RATE
    assert high_frequency_share(np.ones((200, 3)), RATE) == pytest.approx(0.0, abs=1e-12)
    assert high_frequency_share(np.sin(2 * np.pi * 6 * frames)[:, None], RATE) > 0.99


@pytest.mark.parametrize("cls", [SparcRanker, JerkRanker, PsdRanker])
def test_a_still_demo_scores_zero_and_finite(cls) -> None:
    still = demo("demo_9", np.tile(START, (40, 1)))
    [found] = cls().score([still])
    assert math.isfinite(found.score) and found.score == 0.0


@pytest.mark.parametrize("cls", [SparcRanker, JerkRanker, PsdRanker])
def test_scores_do_not_depend_on_demo_order_or_company(cls) -> None:
    method = cls()
    forward = scores(method)
    assert scores(method, DEMOS[::-1]) == forward
    assert scores(method, DEMOS[1:2]) == {"demo_1": forward["demo_1"]}


@pytest.mark.parametrize("cls", [SparcRanker, JerkRanker, PsdRanker])
def test_fit_needs_no_labels_and_score_needs_no_fit(cls) -> None:
    unfitted = scores(cls())
    method = cls()
    calls: list[float] = []
    method.fit([], progress=lambda fraction, _message: calls.append(fraction))
    method.fit(DEMOS)  # unlabeled demos are fine too
    assert calls == [1.0] and scores(method) == unfitted
    with pytest.raises(TypeError):
        method.fit(["demo_0"])


@pytest.mark.parametrize("cls", [SparcRanker, JerkRanker, PsdRanker])
def test_errors_name_the_demo_and_the_problem(cls) -> None:
    method = cls()
    no_key = Demo("demo_4", {"object": np.zeros((30, 10))}, np.zeros((30, 7)))
    with pytest.raises(ValueError, match=r"demo_4: .* needs obs/robot0_eef_pos, which it lacks \(it has: object\)"):
        method.score([no_key])
    with pytest.raises(ValueError, match="demo_4: .*lacks"):
        method.fit([no_key])
    with pytest.raises(ValueError, match=r"demo_5: too short for .*: 3 frames, at least 4 needed"):
        method.score([demo("demo_5", reach()[:3])])
    gap = reach()
    gap[7, 1] = np.nan
    with pytest.raises(ValueError, match="demo_6: obs/robot0_eef_pos holds non-finite values"):
        method.score([demo("demo_6", gap)])
    other = cls(eef_key="robot1_eef_pos")
    with pytest.raises(ValueError, match="demo_0: .* needs obs/robot1_eef_pos"):
        other.score(DEMOS[:1])


def test_constructor_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="control_rate_hz must be a positive number"):
        SparcRanker(control_rate_hz=0.0)
    with pytest.raises(ValueError, match="eef_key must name an obs key"):
        JerkRanker(eef_key="")
    with pytest.raises(ValueError, match=r"cutoff_hz must lie between 0 and Nyquist \(5 Hz\)"):
        PsdRanker(control_rate_hz=10.0, cutoff_hz=5.0)


def test_the_control_rate_changes_physical_scores_but_not_sparc_much() -> None:
    positions = reach()
    at_20, at_40 = JerkRanker(control_rate_hz=20.0), JerkRanker(control_rate_hz=40.0)
    assert scores(at_40, DEMOS[:1])["demo_0"] == pytest.approx(8 * scores(at_20, DEMOS[:1])["demo_0"])
    # The same path in half the time is the same movement to SPARC, whose cutoff adapts.
    assert sparc(speed_profile(positions, 40.0), 40.0) == pytest.approx(sparc(speed_profile(positions, 20.0), 20.0),
                                                                        abs=0.02)


@pytest.mark.parametrize("env_args, rate", [
    ({"env_name": "Lift", "env_kwargs": {"control_freq": 10}}, 10.0),
    ({"env_kwargs": {"control_freq": 15.5}}, 15.5),
    ({"env_kwargs": {}}, 20.0),
    (None, 20.0),
    ({"env_kwargs": {"control_freq": "fast"}}, 20.0),
    ({"env_kwargs": {"control_freq": True}}, 20.0),
    ({"env_kwargs": {"control_freq": -5}}, 20.0),
    ({"env_kwargs": {"control_freq": 1e300}}, 20.0),
    ({"env_kwargs": [1, 2]}, 20.0),
])
def test_file_control_rate_reads_robomimic_env_args_and_distrusts_them(env_args, rate) -> None:
    assert file_control_rate(env_args) == rate
